"""The areas check (issue 31): where each operation ended against the goal table, so that the
operator's areas moving is alarmed within a few operations; after its alarm the learner's first
candidate is the running network with the recent goal table, untrained, on a minute of data
held out, then the retrainings as after any alarm."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from runtime.learning.areacheck import AreasCheck
from runtime.learning.learner import DATA_MARGIN_MIN, ContinuousLearner
from runtime.learning.settings import LearningSettings

MU = np.array([[0.25, 1.15, 0.25], [0.25, -1.15, 0.25], [-1.8, 0.0, 0.25]])
CYCLE = [0, 1, 0, 2, 1, 0, 1, 2]


def _ended_at(rng, mu, op, sigma=0.1):
    p = mu[op].copy()
    p[:2] += rng.normal(0.0, sigma, 2)
    return p


def test_the_operations_places_alarm_when_the_areas_moved_and_not_before():
    rng = np.random.default_rng(4)
    chk = AreasCheck(3)
    t, op = 0.0, 0
    # 2000 operations of the unchanged cell, each ending at its goal's spread (0.1 m, the
    # paper's sigma), some without a fresh estimate of the operator
    for k in range(2000):
        nxt = CYCLE[k % len(CYCLE)]
        if nxt == op:
            nxt = (op + 1) % 3
        x_h = None if k % 17 == 0 else _ended_at(rng, MU, op)
        chk.press(t, nxt, x_h)
        assert not chk.changed, (k, chk.status())
        t, op = t + 10.0, nxt
    assert chk.checked > 1800
    for j in range(3):  # each operation's place, learnt from its first three ends
        assert np.linalg.norm(chk.place(j) - MU[j, :2]) < 0.25
    # the areas mirrored across the x-z plane: packing and inspection swap places, refill
    # (on the plane) stays; three of the next four ended operations are off
    moved = MU * [1.0, -1.0, 1.0]
    presses = 0
    for k in range(8):
        nxt = CYCLE[k % len(CYCLE)]
        if nxt == op:
            nxt = (op + 1) % 3
        chk.press(t, nxt, _ended_at(rng, moved, op))
        presses += 1
        t, op = t + 10.0, nxt
        if chk.changed:
            break
    assert chk.changed and 3 <= presses <= 5
    # onset: the start of the first moved operation in the window
    first_moved = next(s for s in chk.recent if s[1] > chk.tol_m)
    assert chk.onset_t_s() == first_moved[0]
    assert chk.status()["moved"] >= 3
    # back where they were: not changed any more once at most one of the window is off
    for _ in range(4):
        nxt = (op + 1) % 3
        chk.press(t, nxt, _ended_at(rng, MU, op))
        t, op = t + 10.0, nxt
    assert not chk.changed


def test_a_run_boundary_the_same_operation_and_an_unlearnt_place_are_not_checked():
    chk = AreasCheck(3, need=1, window=1, learn=1)
    assert chk.press(0.0, 0, None) is None  # the first press: nothing ended yet
    assert chk.press(5.0, 1, MU[0]) is None  # operation 0's place learnt, not checked
    chk.new_run()
    assert chk.press(8.0, 0, MU[2]) is None  # the operation under way's start unknown
    assert chk.press(9.0, 0, MU[2]) is None  # the same operation again: it goes on
    assert chk.press(12.0, 1, MU[1]) == pytest.approx(np.linalg.norm(MU[1, :2] - MU[0, :2]))
    assert chk.changed and chk.onset_t_s() == 8.0
    with pytest.raises(ValueError, match="need 1 <= need"):
        AreasCheck(3, need=5, window=4)


def test_the_model_check_says_the_areas_moved():
    from runtime.learning.monitor import ModelFitMonitor
    from runtime.scheduling.base import GoalTable

    class M:
        meta = {"n_ahead": 1, "test_mse": 0.01}
        goal_table = GoalTable(("a", "b", "c"), MU.astype(np.float32),
                               np.full((3, 3), 0.1, np.float32))

        def predict(self, X):
            return np.zeros(len(X), np.float32)

    def shift(mon, places, t0):  # operations 10 s long, ending at ``places``, to an alarm
        op, t = 0, t0
        for k in range(8):
            nxt = [1, 0][k % 2]
            mon.operation(t, nxt, places[op])
            op, t = nxt, t + 10.0
            if mon.drifted:
                return

    mon = ModelFitMonitor(M(), operations=False)
    assert "areas" not in mon.status()  # nothing checked yet
    shift(mon, MU, 0.0)  # the places learnt (three ends each), then checked
    assert not mon.drifted and mon.status()["areas"]["moved"] == 0
    shift(mon, MU * [1.0, -1.0, 1.0], 100.0)
    assert mon.drifted and mon.drift_by == "areas"
    # the first moved: the operation that started at 70 s (the first shift's last) and ended
    # at the second shift's first press
    assert mon.onset_t_s() == 70.0 and mon.status()["areas"]["moved"] == 3
    off = ModelFitMonitor(M(), operations=False, areas=False)
    shift(off, MU, 0.0)
    shift(off, MU * [1.0, -1.0, 1.0], 100.0)
    assert off.areas is None and not off.drifted


def test_after_an_areas_alarm_the_untrained_candidate_comes_first(registry, tmp_path):
    st = LearningSettings(registry=str(registry.root))
    assert st.regoal_first and st.regoal_min == 1.0
    ln = ContinuousLearner(registry, st, live=tmp_path / "live", scenario="paper-real",
                           loader=lambda spec: None)
    ln.ctl = SimpleNamespace(fit=SimpleNamespace(onset_t_s=lambda: 100.0), now_s=130.0)
    quick_due = 100.0 + 60.0 * (2 * st.regoal_min + DATA_MARGIN_MIN)
    ln._on_event({"kind": "model_drift", "t_s": 130.0, "drift_by": "areas"})
    assert not ln.busy
    ln._on_event({"kind": "task_end", "t_s": quick_due - 1.0})
    assert not ln.busy
    ln._on_event({"kind": "task_end", "t_s": quick_due + 2.0})
    (trig,) = ln._triggers
    assert trig["untrained"] and trig["onset_t_s"] == 100.0
    # the job it starts: no training, a minute held out, the rest of the data since the onset
    # to take the goals from
    started = {}

    def fake_start(registry, **kw):
        started.update(kw)
        return SimpleNamespace(), SimpleNamespace(id="m0002", recent_min=kw["recent_min"])

    import runtime.learning.learner as learner_mod

    real, learner_mod.start_job = learner_mod.start_job, fake_start
    try:
        ln._start(trig)
    finally:
        learner_mod.start_job = real
    assert started["train"] is False and started["holdout_min"] == 1.0
    assert started["recent_min"] == pytest.approx((quick_due + 2.0 - 100.0) / 60.0 - 1.0)
    assert ln.job_info["untrained"]
    # once it is settled (whatever its verdict): the first retraining, when its data are there
    ln._triggers.clear()
    ln.job = None
    ln.ctl.now_s = quick_due + 30.0
    ln._after_drift_job(ln.job_info)
    assert not ln.busy and ln._deferred[2] is False
    due = 100.0 + 60.0 * (st.holdout_min + st.min_recent_min + DATA_MARGIN_MIN)
    assert ln._deferred[0] == pytest.approx(due)
    ln._on_event({"kind": "task_end", "t_s": due + 1.0})
    (trig2,) = ln._triggers
    assert not trig2["untrained"] and trig2["onset_t_s"] == 100.0
    # another check's alarm: as before, trained at once when the data are there
    ln3 = ContinuousLearner(registry, st, live=tmp_path / "live", scenario="paper-real",
                            loader=lambda spec: None)
    ln3.ctl = SimpleNamespace(fit=SimpleNamespace(onset_t_s=lambda: 100.0), now_s=due)
    ln3._on_event({"kind": "model_drift", "t_s": due, "drift_by": "errors"})
    assert not ln3._triggers[0]["untrained"]
    off = ContinuousLearner(registry, LearningSettings(registry=str(registry.root),
                                                       regoal_first=False),
                            live=tmp_path / "live", scenario="paper-real",
                            loader=lambda spec: None)
    off.ctl = SimpleNamespace(fit=SimpleNamespace(onset_t_s=lambda: 100.0), now_s=due)
    off._on_event({"kind": "model_drift", "t_s": due, "drift_by": "areas"})
    assert not off._triggers[0]["untrained"]


def test_an_untrained_job_is_the_running_network_with_the_recent_goals(tmp_path, cell_model):
    """JobSpec train=False: nothing trained; the candidate is the parent's weights, byte for
    byte, with the goal table of the data's recent part, validated on the held-out part."""
    from runtime.learning.jobspec import JobSpec
    from runtime.learning.model import WEIGHTS
    from runtime.learning.registry import Registry
    from runtime.learning.retrain import run_job

    model, data, cfg = cell_model
    reg = Registry.create(tmp_path / "registry", cfg)
    reg.promote(reg.add(model, cfg=cfg), by="test")
    mid = reg.allocate_id()
    spec = JobSpec(id=mid, registry=str(reg.root), scenario="paper-real", parent="m0001",
                   reason="drift", live=str(data), recent_min=1.0, holdout_min=1.0,
                   min_recent_min=1.0, older_share=0.0, seed=0, train=False)
    spec.write(reg.job_dir(mid))
    res = run_job(reg.job_dir(mid))
    assert res["test_mse"] is None and res["train_wall_s"] == 0.0
    d = reg.root / "models" / mid
    meta = json.loads((d / "model.json").read_text())
    lin = meta["lineage"]
    assert lin["network"].startswith("the running model's") and lin["trained_from"] is None
    assert lin["init_weights_sha256"] is None
    assert (d / WEIGHTS).read_bytes() == (model / WEIGHTS).read_bytes()
    assert "trained_network" not in lin["validation"]
    assert lin["validation"]["minutes"] == pytest.approx(1.0, abs=0.05)
    assert lin["goal_table"]["from"] == "the recent data"
