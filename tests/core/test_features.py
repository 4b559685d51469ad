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


def test_a_decision_before_its_sample_gets_the_velocity_that_sample_will_have(tmp_path):
    """The controller decides in a tick before that tick's sample is recorded: the velocity
    it gives the model is the one the recording (the training data) has at that row."""
    xs = [(0.03 * i + 0.002 * i * i, 0.01 * i, 0.25) for i in range(12)]
    ds = _dataset(tmp_path, [(0, round(0.1 * i, 3), x, 0) for i, x in enumerate(xs)])
    rec = human_velocity(ds)
    h = HumanHistory(0.1)
    for i, x in enumerate(xs):
        live = h.velocity_at(round(0.1 * i, 3), np.array(x))  # before the push
        if i < VELOCITY_LAG:
            assert live is None and np.isnan(rec[i]).all()
        else:
            np.testing.assert_allclose(live, rec[i], atol=1e-4)  # the recording's 5 digits
        h.push(round(0.1 * i, 3), np.array(x))
        # after the push (a second decision in the same tick): the pushed sample's
        v, again = h.velocity(), h.velocity_at(round(0.1 * i, 3), np.array(x))
        assert (v is None and again is None) or np.allclose(v, again)
    assert h.velocity_at(1.2, None) is None  # no estimate now: absent, as recorded
    np.testing.assert_allclose(h.velocity_at(1.13, np.zeros(3)), h.velocity())  # off the grid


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


def test_place_time_is_measured_to_the_return_above_the_pick_point(tmp_path):
    from runtime.learning.features import place_time_remaining

    pick, box = (0.45, 0.0, 0.05), (0.0, 0.6, 0.05)
    above = np.array([0.45, 0.0, 0.2])
    w = DatasetWriter(tmp_path / "d", "unit", 0.1, ["a"], ["B0"])
    w.new_run()
    t = 0.0

    def row(x, g):
        nonlocal t
        w.sample(t, x, (1.0, 1.0, 0.25), g, 0, 0.5)
        t = round(t + 0.1, 3)

    for _ in range(5):  # the pick: goal the pick point
        row(above, pick)
    for k in range(20):  # out to the box (goal the box) ...
        row(above + (k / 19) * (np.array([0.0, 0.6, 0.2]) - above), box)
    for k in range(1, 16):  # ... and back, goal the pick point again
        row(np.array([0.0, 0.6, 0.2]) + (k / 15) * (above - np.array([0.0, 0.6, 0.2])), pick)
    for _ in range(5):  # the next pick
        row(above, pick)
    for k in range(10):  # a place the recording does not see to its end
        row(above + (k / 19) * (np.array([0.0, 0.6, 0.2]) - above), box)
    w.close()
    ds = load_dataset(tmp_path / "d")
    r = place_time_remaining(ds, pick)
    assert np.isnan(r[:5]).all() and np.isnan(r[25:45]).all()  # not place samples
    # 20 samples out, back above the pick point at the 15th sample of the return
    np.testing.assert_allclose(r[5:25], 3.4 - 0.1 * np.arange(20), atol=1e-6)
    assert np.isnan(r[45:]).all()  # no end in the recording: no target
    goals = goal_table_from_dataset(ds)
    wnd = build_features(ds, goals, 1.0, "paper", "place_s", pick)
    assert list(wnd.index) == list(range(5, 25))
    np.testing.assert_allclose(wnd.y, r[5:25], atol=1e-5)
    with pytest.raises(ValueError, match="needs the cell's pick point"):
        build_features(ds, goals, 1.0, "paper", "place_s")


def test_a_motion_place_time_model_trains_saves_loads_and_schedules(tmp_path):
    """The whole path on a little simulated data: the motion inputs and the place_s target in
    model.json, predictions in seconds, greedy taking the shortest predicted place, the model
    check completing on the place's end."""
    from runtime.collect import collect
    from runtime.config import load_scenario
    from runtime.learning.model import SlowdownModel
    from runtime.learning.monitor import ModelFitMonitor
    from runtime.learning.train import train_model
    from runtime.scheduling.base import BoxState, DecisionContext
    from runtime.scheduling.learned import GreedyPolicy

    cfg = load_scenario("paper-real")
    collect(cfg, 8.0, tmp_path / "data", seed=5, progress=False)
    ds = load_dataset(tmp_path / "data")
    res = train_model(ds, horizon_s=10.0, hidden_layers=3, max_epochs=4, seed=0,
                      feature_set="motion", target="place_s", pick_m=cfg.robot.pick_position_m)
    res.model.save(tmp_path / "m")
    m = SlowdownModel.load(tmp_path / "m", cfg)
    assert m.feature_set == "motion" and m.target == "place_s"
    assert m.meta["features"][-3:] == ["v_h_x", "v_h_y", "t_op_s"]
    ctx = DecisionContext(0.0, np.array(cfg.robot.pick_position_m) + (0, 0, 0.15),
                          np.array([0.3, 1.2, 0.25]), 0, BoxState.from_config(cfg),
                          cfg.action_goals(), np.array(cfg.robot.pick_position_m),
                          h_op_elapsed_s=3.0, v_h=np.array([0.0, 0.4]))
    d = GreedyPolicy(m).select(ctx)
    X, _ = model_inputs(m, ctx.x_r, ctx.x_h, cfg.action_goals(), m.goal_table.mu[0], ctx.v_h,
                        3.0)
    seconds = m.predict(X)
    assert (seconds > 1.0).all()  # seconds, not a fraction
    np.testing.assert_allclose(d.scores, -seconds, rtol=1e-5)
    assert d.action == int(np.argmin(seconds)) and "fallback" not in d.info
    mon = ModelFitMonitor(m, window=2, ratio=2.0)
    pred = mon.decision(10.0, d.action, ctx.x_r, ctx.x_h, cfg.action_goals()[d.action], 0,
                        v_h=ctx.v_h, t_op_s=3.0)
    assert mon.sample(0.5) == []  # a place_s check is not completed by samples
    (c,) = mon.place_done(21.5)
    assert c.predicted == pytest.approx(pred) and c.realized == pytest.approx(11.5)
