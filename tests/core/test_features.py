"""The motion feature set: the operator's velocity and the time in the current operation, on a
recording (training) and live (HumanHistory, the decision context), with the same definition."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.dataset import DatasetWriter, load_dataset
from runtime.learning.features import (
    FEATURE_SETS,
    T_OP_CAP_S,
    VELOCITY_LAG,
    HumanHistory,
    build_features,
    goal_table_from_dataset,
    human_velocity,
    model_inputs,
    op_elapsed,
)


def _dataset(tmp_path, rows):
    """rows: (run, t_s, x_h or None, h_op)"""
    w = DatasetWriter(tmp_path / "d", "unit", 0.1, ["a", "b"], ["B0", "B1"])
    run = None
    for r, t, xh, op in rows:
        if r != run:
            w.new_run()
            run = r
        w.sample(t, (0.4, 0.0, 0.2), xh, (0.4, 0.5, 0.05), op, 0.5)
    w.close()
    return load_dataset(tmp_path / "d")


def test_velocity_is_the_finite_difference_over_the_10hz_grid(tmp_path):
    # walking at (0.8, -0.4) m/s from t = 1.0 s; the tracker loses the person at t = 3.0 s
    rows = []
    for i in range(40):
        t = 0.1 * i
        x = None if i == 30 else (0.8 * max(0.0, t - 1.0), -0.4 * max(0.0, t - 1.0), 0.25)
        rows.append((0, round(t, 3), x, 0))
    ds = _dataset(tmp_path, rows)
    v = human_velocity(ds)
    assert np.isnan(v[:VELOCITY_LAG]).all()  # no reading L samples back yet
    # fully in the walk: exactly the walking speed; at its start, the mean over the 0.5 s
    np.testing.assert_allclose(v[20], (0.8, -0.4), atol=1e-3)
    np.testing.assert_allclose(v[12], (0.8 * 0.2 / 0.5, -0.4 * 0.2 / 0.5), atol=1e-3)
    np.testing.assert_allclose(v[5], (0.0, 0.0), atol=1e-6)
    # absent where either end of the difference is missing (stale at sample 30)
    assert np.isnan(v[30]).all() and np.isnan(v[30 + VELOCITY_LAG]).all()
    assert not np.isnan(v[29]).any() and not np.isnan(v[30 + VELOCITY_LAG + 1]).any()


def test_velocity_never_spans_a_gap_or_a_run_boundary(tmp_path):
    rows = [(0, round(0.1 * i, 3), (0.1 * i, 0.0, 0.25), 0) for i in range(10)]
    rows += [(0, round(5.0 + 0.1 * i, 3), (0.1 * i, 0.0, 0.25), 0) for i in range(10)]  # 4 s gap
    rows += [(1, round(0.1 * i, 3), (0.0, 0.1 * i, 0.25), 0) for i in range(10)]  # a new run
    ds = _dataset(tmp_path, rows)
    v = human_velocity(ds)
    for start in (10, 20):
        assert np.isnan(v[start:start + VELOCITY_LAG]).all()
        np.testing.assert_allclose(v[start + VELOCITY_LAG], (1.0, 0.0) if start == 10
                                   else (0.0, 1.0), atol=1e-6)


def test_time_in_operation_counts_from_the_change_and_is_unknown_before_it(tmp_path):
    ops = [0] * 5 + [1] * 10 + [0] * 5
    rows = [(0, round(0.1 * i, 3), (0.0, 0.0, 0.25), op) for i, op in enumerate(ops)]
    rows += [(1, round(0.1 * i, 3), (0.0, 0.0, 0.25), 1) for i in range(5)]
    ds = _dataset(tmp_path, rows)
    t = op_elapsed(ds)
    assert np.isnan(t[:5]).all()  # the recording starts part-way through an operation
    np.testing.assert_allclose(t[5:15], 0.1 * np.arange(10), atol=1e-6)
    np.testing.assert_allclose(t[15:20], 0.1 * np.arange(5), atol=1e-6)
    assert np.isnan(t[20:]).all()  # a new run: unknown again
    capped = op_elapsed(ds, cap_s=0.35)  # long operations are capped (at T_OP_CAP_S)
    np.testing.assert_allclose(capped[5:15], np.minimum(0.1 * np.arange(10), 0.35), atol=1e-6)


def test_the_motion_set_extends_the_papers_inputs(tmp_path):
    ops = [0] * 30 + [1] * 60
    rows = [(0, round(0.1 * i, 3), (0.05 * i, 0.0, 0.25), op) for i, op in enumerate(ops)]
    ds = _dataset(tmp_path, rows)
    goals = goal_table_from_dataset(ds)
    paper = build_features(ds, goals, 1.0, "paper")
    motion = build_features(ds, goals, 1.0, "motion")
    assert paper.X.shape[1] == 12 and motion.X.shape[1] == len(FEATURE_SETS["motion"]) == 15
    # motion rows are the paper's rows that also have a velocity and a time in the operation
    assert set(motion.index) <= set(paper.index) and motion.index.min() >= 30
    i = int(np.flatnonzero(motion.index == 40)[0])
    np.testing.assert_allclose(motion.X[i, :12], paper.X[list(paper.index).index(40)])
    np.testing.assert_allclose(motion.X[i, 12:], (0.5, 0.0, 1.0), atol=1e-5)
    with pytest.raises(ValueError, match="feature set must be one of"):
        build_features(ds, goals, 1.0, "future")


def test_live_history_gives_the_recordings_velocity():
    h = HumanHistory(0.1)
    for i in range(VELOCITY_LAG):
        h.push(0.1 * i, np.array([0.8 * 0.1 * i, 0.0, 0.25]))
        assert h.velocity() is None  # not L samples yet
    h.push(0.1 * VELOCITY_LAG, np.array([0.8 * 0.1 * VELOCITY_LAG, 0.0, 0.25]))
    np.testing.assert_allclose(h.velocity(), (0.8, 0.0), atol=1e-9)
    h.push(0.6, None)  # stale now: absent
    assert h.velocity() is None
    for i in range(VELOCITY_LAG):
        h.push(0.7 + 0.1 * i, np.array([0.0, 0.0, 0.25]))
    assert h.velocity() is None  # the reading L samples back is the stale one
    h.push(1.2, np.array([0.0, 0.0, 0.25]))
    np.testing.assert_allclose(h.velocity(), (0.0, 0.0))
    h.push(9.0, np.array([1.0, 0.0, 0.25]))  # a gap (a pause): not on the grid
    assert h.velocity() is None


class _MotionModel:
    feature_set = "motion"
    t_op_default_s = 7.5


def test_decision_inputs_say_what_was_substituted():
    goals = np.array([[0.1, 0.5, 0.05], [0.5, -0.5, 0.05]])
    X, notes = model_inputs(_MotionModel(), np.zeros(3), np.ones(3), goals, np.ones(3),
                            np.array([0.3, -0.2]), 200.0)
    assert X.shape == (2, 15) and notes == []
    np.testing.assert_allclose(X[:, 12:], [[0.3, -0.2, T_OP_CAP_S]] * 2, atol=1e-6)
    X, notes = model_inputs(_MotionModel(), np.zeros(3), np.ones(3), goals, np.ones(3))
    np.testing.assert_allclose(X[0, 12:], (0.0, 0.0, 7.5))
    assert len(notes) == 2 and "standing" in notes[0] and "training mean" in notes[1]
    X, notes = model_inputs(object(), np.zeros(3), np.ones(3), goals, np.ones(3), None, None)
    assert X.shape == (2, 12) and notes == []  # the paper's set needs neither
