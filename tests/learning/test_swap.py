"""The cell that keeps learning, on the simulated cell: a change is detected, retrained for in
a separate process, the candidate validated and swapped in at a task boundary; rollback
restores the parent; the session replays exactly, swaps included."""

from __future__ import annotations

import json

import pytest

from runtime.controller.session import open_session
from runtime.dataset import read_events
from runtime.experiments.adaptation import apply_change, changed_config

# a bound on hanging (the retraining processes and the trained model of the fixture take
# minutes on a loaded machine), not a speed check
pytestmark = pytest.mark.timeout(1200)


def test_a_change_is_retrained_for_and_swapped_at_a_task_boundary_and_rolled_back(
        tmp_path, registry, learning_session, cell_model, lh):
    _, _, cfg = cell_model
    reg = registry
    # the first candidate trained (regoal_first off: no untrained one before it; that one is
    # tests/learning/test_areas_check.py's)
    st = lh.learning_station(reg, followups=0, holdout_min=2.0, regoal_first=False)
    s = learning_session(reg, station=st, max_tasks=150, record_streams=tmp_path / "rec")
    ctl, ln = s.controller, s.learner
    new = changed_config(cfg, "areas")
    mark: dict = {}
    models_seen: list[str] = []

    def on_tick() -> None:
        if "changed" not in mark and ctl.tasks_done >= 30:
            apply_change(s, new)  # the operator's areas move
            mark["changed"] = ctl.now_s
        if ln.busy:  # freeze the simulated world while the learner works
            lh.wait_learner(ln, "the retraining")
        path = str(ctl.model.path)
        if not models_seen or models_seen[-1] != path:
            models_seen.append(path)
        if "swapped" not in mark and ln.running_id == "m0002":
            mark["swapped"] = ctl.tasks_done
        if "swapped" in mark and "rollback" not in mark and ctl.tasks_done >= mark["swapped"] + 5:
            mark["rollback"] = reg.rollback(by="test")  # as `hrc-cell models rollback` does
            # the learner (its own thread) sees it in the registry and stages the parent
            lh.wait_for(lambda: ctl.snapshot(history=False)["staged_policy"], "the rollback staged")
        if "rollback" in mark and "stop" not in mark and ln.running_id == "m0001":
            mark["stop"] = ctl.tasks_done
        if "stop" in mark and ctl.tasks_done >= mark["stop"] + 3:
            ctl.command("stop", "test")

    s.run(on_tick=on_tick)
    s.close()
    ev = read_events(s.out)
    drift = [e for e in ev if e["kind"] == "model_drift"]
    assert drift and drift[0]["t_s"] > mark["changed"]  # found after the change, not before
    assert not [e for e in drift if e["t_s"] <= mark["changed"]]
    # by the areas check (runtime/learning/areacheck.py): where the operations ended
    assert drift[0]["drift_by"] == "areas" and drift[0]["areas"]["moved"] >= 3
    # the candidate: trained for the drift, on m0001, validated better, promoted
    meta = reg.model_meta("m0002")
    lin = meta["lineage"]
    assert lin["reason"] == "drift" and lin["parent"] == "m0001"
    val = lin["validation"]
    assert val["verdict"] == "better" and val["candidate_mse"] <= 0.9 * val["parent_mse"]
    assert val["candidate_ranking_mse"] <= 0.9 * val["parent_ranking_mse"]
    # the operator's areas moved: the older data are of another cell, none are drawn
    sc = lin["data"]["same_cell"]
    assert sc["same"] is False and sc["areas_shift_m"] > sc["areas_m"]
    assert sc["older_share"] == 0.0
    assert not [src for src in lin["data"]["sources"] if src["role"] == "older"]
    # and the operator is told which part of the cell changed
    why = next(h["why"] for h in ln.history if h.get("model") == "m0002")
    assert f"areas moved up to {sc['areas_shift_m']:.2f} m (changed" in why
    # held out: blocked in time after everything it was trained on, never seen in training
    (run_h, t0_h, _), = val["ranges"]
    recent = [src for src in lin["data"]["sources"] if src["role"] == "recent"][0]
    assert max(t for r, _, t in recent["ranges"] if r == run_h) + val["gap_s"] <= t0_h
    assert [e["event"] for e in reg.log() if e.get("model") == "m0002"][:2] == [
        "added", "promoted"]
    # swapped at task boundaries only: each switch comes between a task's end and the next
    # task's start, at the same instant as that start
    switches = [i for i, e in enumerate(ev) if e["kind"] == "policy_switched"]
    labels = [ev[i]["label"] for i in switches]
    assert labels[0] == "m0002 (drift)" and labels[-1].startswith("m0001 (rollback")
    for i in switches:
        nxt = next(e for e in ev[i + 1:] if e["kind"] in ("task_start", "task_end"))
        prev = next(e for e in reversed(ev[:i]) if e["kind"] in ("task_start", "task_end"))
        assert nxt["kind"] == "task_start" and nxt["t_s"] == ev[i]["t_s"]
        assert prev["kind"] == "task_end"
    # the model the controller ran: m0001, then the candidate, then the parent again
    d1, d2 = str(reg.model_dir("m0001")), str(reg.model_dir("m0002"))
    assert models_seen == [d1, d2, d1]
    assert ln.running_id == "m0001" and reg.current() == "m0001"
    assert ln.status()["swaps"] == 2
    # the recording replays to the same samples, the swaps loading the registry's models
    rep = open_session(cfg, backend="replay", streams=tmp_path / "rec", mode="execute",
                       policy="greedy", model_dir=d1, out=tmp_path / "rep", max_tasks=150,
                       seed=2, web=False, keyboard=False, autostart=True)
    try:
        rep.run()
    finally:
        rep.close()
    assert rep.learner is None
    assert (tmp_path / "rep" / "samples.csv").read_text() == (s.out / "samples.csv").read_text()
    rep_sw = [e["label"] for e in read_events(tmp_path / "rep")
              if e["kind"] == "policy_switched"]
    assert rep_sw == labels
    assert json.loads((reg.root / "log.jsonl").read_text().splitlines()[-1])["event"] == \
        "deployed"


def test_a_change_of_the_operators_habits_is_found_by_the_operations_check_and_waited_for(
        tmp_path, registry, learning_session, cell_model, lh):
    """The habits change (operations half as long, always in the same order): the operations
    check alarms within a few tasks, and the retraining waits until the data since the change
    can fill its held-out and recent minutes, then trains on those."""
    from runtime.learning.learner import DATA_MARGIN_MIN

    _, _, cfg = cell_model
    st = lh.learning_station(registry, followups=0)
    s = learning_session(registry, station=st, max_tasks=80)
    ctl, ln = s.controller, s.learner
    new = changed_config(cfg, "habits")
    mark: dict = {}

    def on_tick() -> None:
        if "changed" not in mark and ctl.tasks_done >= 20:
            apply_change(s, new)
            mark["changed"] = (ctl.now_s, ctl.tasks_done)
        if ln.busy:  # freeze the simulated world while the learner works
            lh.wait_learner(ln, "the retraining")
        if ln.history and "stop" not in mark:
            mark["stop"] = ctl.tasks_done
            ctl.command("stop", "test")

    s.run(on_tick=on_tick)
    s.close()
    ev = read_events(s.out)
    changed_t, changed_task = mark["changed"]
    drift = [e for e in ev if e["kind"] == "model_drift"]
    assert drift and drift[0]["drift_by"] == "operations", drift[:1]
    assert drift[0]["t_s"] > changed_t
    tasks_to_alarm = sum(1 for e in ev if e["kind"] == "task_end"
                         and changed_t < e["t_s"] <= drift[0]["t_s"])
    assert tasks_to_alarm <= 12, tasks_to_alarm  # the errors' check needed 40+ here
    assert drift[0]["operations"]["mean_surprise"] > 2.5
    warn = [e for e in ev if e["kind"] == "warning" and e.get("warning") == "model"]
    assert warn and "operations last otherwise" in warn[0]["text"]
    (h,) = ln.history[:1]
    assert h["reason"] == "drift" and "waiting for data" in h["by"]
    onset = h["onset_t_s"]
    assert abs(onset - changed_t) < 60.0  # the change point, within a few operations
    need = 60.0 * (st.learning.holdout_min + st.learning.min_recent_min + DATA_MARGIN_MIN)
    assert h["trigger_t_s"] >= onset + need  # waited for the data since the change
