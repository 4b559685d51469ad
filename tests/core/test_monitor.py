"""The model-fit monitor (runtime/learning/monitor.py): predictions checked against what the
cell then does, a warning when the model no longer fits, in the controller on the sim."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime.config import load_scenario
from runtime.learning.monitor import ModelFitMonitor
from runtime.scheduling.base import GoalTable


class ConstantModel:
    """Predicts ``value`` for every state; a two-sample horizon; test MSE 0.01."""

    def __init__(self, value: float = 0.5) -> None:
        self.value = value
        self.meta = {"n_ahead": 1, "test_mse": 0.01}
        self.goal_table = GoalTable(("a", "b"), np.zeros((2, 3), np.float32),
                                    np.full((2, 3), 0.1, np.float32))
        self.rows = []

    def predict(self, X):
        self.rows.append(np.asarray(X))
        return np.full(len(X), self.value, dtype=np.float32)


def _task(mon: ModelFitMonitor, s: float, box: int = 0):
    mon.decision(0.0, box, np.zeros(3), np.ones(3), np.full(3, 2.0), 1)
    return mon.sample(s) + mon.sample(s)


def test_checks_compare_the_prediction_with_the_mean_s_that_followed():
    m = ConstantModel(0.5)
    mon = ModelFitMonitor(m, window=4, ratio=3.0)
    assert mon.decision(0.0, 1, np.zeros(3), np.ones(3), np.full(3, 2.0), 1) == 0.5
    # the features greedy uses: x_r, x_h, g_r of the chosen box, g_h = the operation's mean
    assert m.rows[-1].shape == (1, 12) and np.allclose(m.rows[-1][0, 6:9], 2.0)
    assert mon.sample(0.2) == []  # one of the two samples of the horizon
    (c,) = mon.sample(0.4)
    assert c.box == 1 and c.realized == pytest.approx(0.3) and c.error_sq == pytest.approx(0.04)
    # nothing to check without a fresh human estimate or a known operation
    assert mon.decision(1.0, 0, np.zeros(3), None, np.zeros(3), 1) is None
    assert mon.decision(1.0, 0, np.zeros(3), np.ones(3), np.zeros(3), None) is None
    assert mon.sample(0.5) == [] and mon.checks == 1
    # a run boundary drops the windows in progress
    mon.decision(2.0, 0, np.zeros(3), np.ones(3), np.zeros(3), 0)
    mon.sample(0.5)
    mon.new_run()
    assert mon.sample(0.5) == [] and mon.checks == 1


def test_drift_needs_a_full_window_above_the_ratio_and_clears_with_hysteresis():
    mon = ModelFitMonitor(ConstantModel(0.5), window=4, ratio=3.0, clip_sigma=10.0)
    for _ in range(3):
        _task(mon, 0.0)  # error 0.25 = 25x the test MSE, but the window is not full yet
    assert not mon.drifted and mon.status()["window"] == 3
    _task(mon, 0.0)
    assert mon.drifted and mon.status()["ratio"] == pytest.approx(25.0)
    for _ in range(3):  # 0.25 / 4 = 6.25x: still above 2x
        _task(mon, 0.5)
    assert mon.drifted
    _task(mon, 0.5)
    assert not mon.drifted and mon.status() == {
        "checks": 8, "window": 4, "recent_mse": 0.0, "baseline_mse": 0.01, "ratio": 0.0,
        "drifted": False, "drift_by": None, "operations": None}
    with pytest.raises(ValueError, match="ratio > 1"):
        ModelFitMonitor(ConstantModel(), ratio=1.0)


WINDOW = 30  # the tests' window (the station's default is 60): a change and a second alarm
# after the swap fit in 110 tasks


def _station(**controller):
    from dataclasses import replace

    from runtime.controller.settings import StationConfig

    base = StationConfig()
    return replace(base, controller=replace(base.controller, model_check_window=WINDOW,
                                            **controller))


def _commissioned_ratio(model_dir, cfg, out, seed: int = 12, tasks: int = 60) -> float:
    """The alarm ratio an integrator would set for this model: 1.5x the highest windowed
    error ratio it reaches over ``tasks`` tasks of another run of the unchanged cell (at least
    3x).

    Why not a fixed ratio: the test's model is trained on 60 min of data, and how far its
    error in operation lies above its test MSE is a lottery on the training: measured on the
    same data, 1.0-2.4x for training seeds 1 and 2 and 5-6x for seed 0 on one machine (which
    passed at 3x on another, where floating point gave another network). With 3x the test
    failed on one machine and not another; the default's false-alarm rate on well-trained
    models is bench/model_check.py's figure (0 in 600 tasks), not this test's."""
    from runtime.controller.session import open_session

    s = open_session(cfg, _station(), mode="execute", policy="greedy", model_dir=model_dir, out=out,
                     max_tasks=tasks, seed=seed, web=False, keyboard=False, autostart=True)
    try:
        s.run()
    finally:
        s.close()
    window = WINDOW
    ratios = [e["ratio"] for e in (json.loads(v) for v in (out / "events.jsonl").read_text()
                                   .splitlines()) if e["kind"] == "model_check"]
    assert len(ratios) > window + 10
    return max(3.0, 1.5 * max(ratios[window - 1:]))  # full windows only


def test_one_long_check_cannot_raise_the_alarm_alone():
    # squared errors enter the window winsorized at clip_sigma baseline deviations: 16x here
    mon = ModelFitMonitor(ConstantModel(0.5), window=4, ratio=3.0)
    for _ in range(3):
        _task(mon, 0.5)
    _task(mon, 0.0)  # 25x the test MSE, counted as 16x: the window's mean is 4x
    assert mon.drifted and mon.status()["ratio"] == pytest.approx(4.0)
    mon = ModelFitMonitor(ConstantModel(0.5), window=8, ratio=3.0)
    for _ in range(7):
        _task(mon, 0.5)
    _task(mon, 0.0)  # one in eight: 2x, no alarm
    assert not mon.drifted and mon.status()["ratio"] == pytest.approx(2.0)


def test_the_onset_is_where_the_errors_went_up():
    mon = ModelFitMonitor(ConstantModel(0.5), window=40, ratio=3.0)  # baseline 0.01
    rng = np.random.default_rng(4)
    def task(t: float, err: float) -> None:
        mon.decision(t, 0, np.zeros(3), np.ones(3), np.full(3, 2.0), 1)
        mon.sample(0.5 + err)
        mon.sample(0.5 + err)

    for k in range(40):  # 28 checks as trained (1x), then 12 of a changed cell (~9x)
        task(float(k), 0.1 if k < 28 else 0.3 + 0.03 * rng.standard_normal())
    assert mon.drifted
    assert mon.onset_t_s() == 28.0  # the first decision after the change
    assert mon.recent[0].t_s == 0.0  # where the window begins: mostly the cell before
    mon = ModelFitMonitor(ConstantModel(0.5), window=10)
    for k in range(5):
        task(float(k), 0.1)
    assert mon.onset_t_s() is None  # too few checks to tell


def test_the_controller_warns_when_the_cell_changes_under_the_model(trained_model, tmp_path):
    from runtime.backends import make_backend
    from runtime.controller.session import open_session
    from sim_backends.safety import make_safety

    model_dir, cfg = trained_model
    ratio = _commissioned_ratio(model_dir, cfg, tmp_path / "commissioning")
    station = _station(model_check_ratio=ratio)
    be = make_backend("sim", cfg, station, seed=2, web=False, keyboard=False)
    s = open_session(cfg, station, backend=be, mode="execute", policy="greedy",
                     model_dir=model_dir, out=tmp_path / "data", max_tasks=110, seed=2,
                     web=False, keyboard=False, autostart=True, record_streams=tmp_path / "rec")
    ctl, cell = s.controller, be.sim
    moved = cfg.with_safety(thresholds_m=(1.0, 1.4, 1.8, 2.2)).safety
    changed_at, swapped = [], []

    def integrator() -> None:  # someone widens the safety zones after 35 tasks
        if ctl.tasks_done == 35 and not changed_at:
            cell.safety = make_safety(moved)
            changed_at.append(ctl.now_s)
        if ctl.fit.drifted and not swapped:  # a model is swapped in (here: the same one)
            ctl.stage_policy(ctl.policy, ctl.model, "execute", "retrained")
            swapped.append(ctl.now_s)

    try:
        s.run(on_tick=integrator)
    finally:
        s.close()
    ev = [json.loads(v) for v in (tmp_path / "data" / "events.jsonl").read_text().splitlines()]
    checks = [e for e in ev if e["kind"] == "model_check"]
    assert len(checks) >= 70  # one per task with a fresh human estimate
    drift = [e for e in ev if e["kind"] == "model_drift"]
    assert drift[0]["t_s"] > changed_at[0]  # no alarm before the change
    assert drift[0]["ratio"] > ratio
    ends = [e["t_s"] for e in ev if e["kind"] == "task_end"]
    assert len(ends) == 110
    after = [t for t in ends if changed_at[0] < t <= drift[0]["t_s"]]
    # found within a window of tasks (3-13 tasks for models of training seeds 0-2)
    assert 1 <= len(after) <= 30
    # the swap at the next task boundary starts a new check (the warning goes) and, the cell
    # still being changed, the new model is found not to fit either after a full window
    switched = next(e for e in ev if e["kind"] == "policy_switched")
    assert switched["t_s"] >= swapped[0] and switched["label"] == "retrained"
    cleared = [e for e in ev if e["kind"] == "warning_cleared" and e["warning"] == "model"]
    assert cleared and cleared[0]["t_s"] == switched["t_s"]
    assert len(drift) == 2 and drift[1]["checks"] == 30
    assert "model" in ctl.warnings and "no longer fits" in ctl.warnings["model"]
    assert ctl.snapshot(history=False)["model_fit"]["drifted"] is True
    # the session replays, model swap included (the model is loaded again from its directory)
    rep = open_session(cfg, station, backend="replay", streams=tmp_path / "rec", mode="execute",
                       policy="greedy", model_dir=model_dir, out=tmp_path / "rep",
                       max_tasks=110, seed=2, web=False, keyboard=False, autostart=True)
    try:
        rep.run()
    finally:
        rep.close()
    assert rep.backend.streams.remaining == 0
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "data" / "samples.csv").read_text()
    assert [e for e in (json.loads(v) for v in (tmp_path / "rep" / "events.jsonl")
                        .read_text().splitlines()) if e["kind"] == "model_drift"] == drift
    with pytest.raises(ValueError, match="model_check_ratio"):
        from runtime.controller.settings import parse_station

        parse_station({"controller": {"model_check_ratio": 1.0}}, "st.toml",
                      load_scenario("paper-real-calm"))


def _ops(rng, n: int, scale: float = 1.0, start_t: float = 0.0):
    """``n`` operations a, b, a, b, ... with durations 6-15 s (x ``scale``): (start t_s, op)."""
    t, out = start_t, []
    for i in range(n):
        out.append((t, i % 2))
        t += scale * rng.uniform(6.0, 15.0)
    return out, t


def test_the_operations_check_alarms_when_the_operations_last_otherwise():
    from runtime.learning.opcheck import OperationsCheck

    rng = np.random.default_rng(5)
    recorded = [rng.uniform(6.0, 15.0, 400), rng.uniform(6.0, 15.0, 400)]
    chk = OperationsCheck(recorded, window=20, limit=2.5)
    same, t = _ops(rng, 2000)
    worst = 0.0
    for ts, op in same:
        chk.press(ts, op)
        if len(chk.recent) == 20:
            worst = max(worst, chk.mean)
    assert not chk.changed and 1.2 < worst < 2.5  # 2,000 operations as recorded: no alarm
    change_t = t
    halved, t = _ops(rng, 60, scale=0.5, start_t=t)
    alarm = None
    for i, (ts, op) in enumerate(halved):
        chk.press(ts, op)
        if chk.changed and alarm is None:
            alarm = i
            onset = chk.onset_t_s()
    assert alarm is not None and alarm <= 12, alarm  # within a dozen operations
    assert abs(onset - change_t) < 30.0  # the first halved ones, within a few operations
    assert chk.status()["changed"] and chk.status()["mean_surprise"] > 2.5
    back, t = _ops(rng, 40, start_t=t)
    for ts, op in back:
        chk.press(ts, op)
    assert not chk.changed  # as recorded again: clears (below limit / 1.5)
    # a run boundary: the operation in progress has no known start, it is not checked
    n = len(chk.recent)
    chk.new_run()
    assert chk.press(t + 100.0, 0) is None and chk.press(t + 110.0, 1) is not None
    assert chk.surprise(0, 10.0) < 0.7 and chk.surprise(0, 1.0) > 5.0
    assert OperationsCheck([np.ones(3)]).surprise(0, 1.0) is None  # too few recorded
    with pytest.raises(ValueError, match="limit > 1"):
        OperationsCheck(recorded, limit=1.0)
    assert len(chk.recent) == min(20, n + 1)


def test_the_model_check_alarms_on_the_operations_and_says_so():
    from runtime.learning.opmodel import OperationModel

    rng = np.random.default_rng(6)
    m = ConstantModel(0.5)
    m.operations = OperationModel(("a", "b"), np.array([[0.0, 1.0], [1.0, 0.0]]),
                                  [np.sort(rng.uniform(6.0, 15.0, 300)) for _ in range(2)],
                                  15.0)
    mon = ModelFitMonitor(m, window=4, ratio=3.0)
    for _ in range(4):
        _task(mon, 0.5)  # the predictions fit
    ops, t = _ops(rng, 30)
    for ts, op in ops:
        mon.operation(ts, op)
    assert not mon.drifted and mon.status()["drift_by"] is None
    halved, _ = _ops(rng, 30, scale=0.5, start_t=t)
    for ts, op in halved:
        mon.operation(ts, op)
    st = mon.status()
    assert mon.drifted and st["drift_by"] == "operations" and st["ratio"] == pytest.approx(0.0)
    assert st["operations"]["changed"] and abs(mon.onset_t_s() - t) < 30.0
    assert not ModelFitMonitor(m, window=4, ratio=3.0, operations=False).operations
