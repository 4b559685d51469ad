"""The field trial on the cell controller (runtime/fieldtrial/live.py), on the simulated cell
in virtual time: the arm recorded before each task, the test's state after it, the winner run
afterwards, a task interrupted by a pause not counted, a restart resumed from the dataset's
record to the verdict an uninterrupted test gives on the same tasks, a replay of the session
file running the same trial, and the report."""

from __future__ import annotations

import pytest

from runtime.config import ConfigError, load_scenario
from runtime.controller.session import SessionError, open_session
from runtime.controller.settings import parse_station
from runtime.dataset import read_events
from runtime.fieldtrial.report import write_report
from runtime.fieldtrial.schedule import BlockSchedule
from runtime.fieldtrial.sequential import SequentialTest
from runtime.fieldtrial.settings import TrialSettings

ARMS = "reactive,round-robin"  # two policies that need no model


@pytest.fixture(scope="module")
def cfg():
    return load_scenario("paper-real")


def station(cfg, **trial):
    return parse_station({"trial": {"max_tasks": 16, "min_blocks": 3, **trial}}, "st.toml",
                         cfg)


def run(cfg, st, out, tasks, *, seed=3, on_tick=None, **kw):
    s = open_session(cfg, st, backend="sim", mode="execute", out=out, max_tasks=tasks,
                     seed=seed, web=False, keyboard=False, autostart=True, trial=ARMS, **kw)
    try:
        s.run(on_tick=None if on_tick is None else (lambda: on_tick(s)))
        assert s.controller.fault_reason is None
        return s.controller
    finally:
        s.close()


def trial_events(out):
    return [e for e in read_events(out) if e["kind"] in ("field_trial", "trial_task",
                                                          "trial_arm", "task_start")]


def refeed(tasks: list[dict], st: TrialSettings) -> list[dict]:
    """The states an uninterrupted test reaches on these recorded tasks (counted ones)."""
    t = SequentialTest(st.config())
    return [(t.observe(e["arm"], e["exec_time_s"]), t.state())[1] for e in tasks
            if e["counted"]]


def test_arms_recorded_before_each_task_then_the_winner_runs(cfg, tmp_path):
    st = station(cfg)
    ctl = run(cfg, st, tmp_path / "d", 20)
    ev = trial_events(tmp_path / "d")
    assert ev[0]["kind"] == "field_trial" and ev[0]["verdict"] == "started"
    sched = BlockSchedule(3, 2)  # the session's seed
    starts = [e for e in ev if e["kind"] == "task_start"]
    tasks = [e for e in ev if e["kind"] == "trial_task"]
    assert len(tasks) == 16 and all(e["counted"] for e in tasks)  # the task limit
    for k, e in enumerate(tasks):
        assert e["slot"] == k and e["arm"] == sched.arm(k)
        assert e["policy"] == ("reactive" if e["arm"] == "A" else "round-robin")
    # each trial task's arm is recorded before it starts, and it ran that arm's policy
    for k, s in enumerate(starts[:16]):
        i = ev.index(s)
        arm_ev = [e for e in ev[:i] if e["kind"] == "trial_arm"][-1]
        assert arm_ev["slot"] == k and s["policy"] == arm_ev["policy"]
    assert sum(e["arm"] == "A" for e in tasks) == 8  # balanced
    # the test's state after every task, as an uninterrupted test on the same times gives it
    assert [e["state"] for e in tasks] == refeed(tasks, st.trial)
    (verdict,) = [e for e in ev if e["kind"] == "field_trial" and "winner" in e]
    assert verdict["verdict"] == tasks[-1]["state"]["verdict"]
    winner = verdict["winner_policy"]
    assert all(s["policy"] == winner for s in starts[16:]) and len(starts) == 20
    snap = ctl.snapshot(history=False)["field_trial"]
    assert snap["tasks"] == 16 and not snap["running"] and snap["winner_policy"] == winner
    rep = write_report(tmp_path / "d", tmp_path / "rep")
    assert rep.verdict == verdict["verdict"] and rep.png.stat().st_size > 10_000
    assert winner in rep.markdown.read_text()


def test_tasks_interrupted_by_a_pause_or_a_protective_stop_are_not_counted(cfg, tmp_path):
    """The operator pauses task 2, the robot stops protectively in task 4: neither counts, the
    next task takes its slot and arm, and the trial goes on."""
    state = {"paused": False, "stopped": False}

    def on_tick(s):
        ctl, cell = s.controller, s.backend.sim
        if not state["paused"] and ctl.tasks_done == 2 and ctl.state == "placing":
            ctl.command("pause")
            state["paused"] = True
        elif not state["stopped"] and ctl.tasks_done == 4 and ctl.state == "placing":
            cell.inject_protective_stop()
            state["stopped"] = True
        elif ctl.state == "paused":
            if cell.robot.protective_stop:
                cell.release_protective_stop()
            ctl.command("resume")

    run(cfg, station(cfg), tmp_path / "d", 10, on_tick=on_tick)
    tasks = [e for e in trial_events(tmp_path / "d") if e["kind"] == "trial_task"]
    assert [e["counted"] for e in tasks] == [True, True, False, True, False] + [True] * 5
    assert "paused" in tasks[2]["why"] and "protective_stop" in tasks[4]["why"]
    assert tasks[3]["slot"] == tasks[2]["slot"] == 2 and tasks[3]["arm"] == tasks[2]["arm"]
    assert tasks[5]["slot"] == tasks[4]["slot"] == 3 and tasks[5]["arm"] == tasks[4]["arm"]
    assert [e["slot"] for e in tasks if e["counted"]] == list(range(8))
    assert tasks[-1]["state"]["tasks"] == 8


def test_a_restart_resumes_to_the_verdict_of_an_uninterrupted_test(cfg, tmp_path):
    # a wide margin: the test's own verdict (equivalent) within a few blocks, not the limit
    st = station(cfg, max_tasks=400, margin_s=6.0, min_blocks=6)
    out = tmp_path / "d"
    run(cfg, st, out, 7)  # stopped in the middle of a block
    first = [e for e in read_events(out) if e["kind"] == "trial_task"]
    assert len(first) == 7
    ctl = run(cfg, st, out, 60, seed=11)  # the restart: another seed for the operator
    ev = trial_events(out)
    heads = [e for e in ev if e["kind"] == "field_trial" and e["verdict"] in ("started",
                                                                              "resumed")]
    assert [h["verdict"] for h in heads] == ["started", "resumed"]
    assert heads[1]["seed"] == 3 and heads[1]["tasks"] == 7  # the trial's own seed
    tasks = [e for e in ev if e["kind"] == "trial_task"]
    assert tasks[:7] == first and len(tasks) > 7  # the verdict came after the restart
    sched = BlockSchedule(3, 2)
    assert [e["arm"] for e in tasks] == sched.arms(len(tasks))
    assert [e["slot"] for e in tasks] == list(range(len(tasks)))
    # the resumed trial's states and verdict: those of one test fed the same tasks
    states = refeed(tasks, st.trial)
    assert [e["state"] for e in tasks] == states
    (verdict,) = [e for e in ev if e["kind"] == "field_trial" and "winner" in e]
    assert verdict["verdict"] == states[-1]["verdict"] == "equivalent"
    assert verdict["winner_policy"] == "round-robin"  # the station's preferred arm (second)
    assert ctl.field_trial.winner == verdict["winner"]
    # a third start of the run: the record holds the verdict, the winner runs at once
    ctl = run(cfg, st, out, 2, seed=12)
    starts = [e for e in read_events(out) if e["kind"] == "task_start"][-2:]
    assert all(s["policy"] == verdict["winner_policy"] for s in starts)
    assert not ctl.field_trial.status()["running"]


def test_a_replay_of_the_session_file_runs_the_same_trial(cfg, tmp_path):
    st = station(cfg)
    out, rec = tmp_path / "d", tmp_path / "s"
    run(cfg, st, out, 10, record_streams=rec)
    s = open_session(cfg, st, backend="replay", streams=rec, mode="execute", out=tmp_path / "r",
                     max_tasks=10, seed=3, web=False, keyboard=False, autostart=True)
    try:
        s.run()
    finally:
        s.close()
    a = [e for e in read_events(out) if e["kind"] == "trial_task"]
    b = [e for e in read_events(tmp_path / "r") if e["kind"] == "trial_task"]
    strip = [{k: v for k, v in e.items() if k != "t_s"} for e in a]
    assert len(a) == 10 and [{k: v for k, v in e.items() if k != "t_s"} for e in b] == strip


def test_station_trial_keys_are_validated(cfg, tmp_path):
    with pytest.raises(ConfigError, match=r"st\.toml.*trial\.block"):
        parse_station({"trial": {"block": 3}}, "st.toml", cfg)
    with pytest.raises(ConfigError, match=r"trial\.margin_s"):
        parse_station({"trial": {"margin_s": 0}}, "st.toml", cfg)
    with pytest.raises(ConfigError, match=r"trial\.alpha"):
        parse_station({"trial": {"alpha": 0.9}}, "st.toml", cfg)
    with pytest.raises(ConfigError, match=r"trial\.max_tasks"):
        parse_station({"trial": {"max_tasks": 2, "block": 4}}, "st.toml", cfg)
    with pytest.raises(ConfigError, match=r"trial.*speed"):
        parse_station({"trial": {"speed": 1}}, "st.toml", cfg)
    st = parse_station({"trial": {"prefer": "greedy"}}, "st.toml", cfg)
    with pytest.raises(SessionError, match=r"st\.toml: trial\.prefer"):
        open_session(cfg, st, backend="sim", mode="execute", out=tmp_path / "x", max_tasks=1,
                     web=False, keyboard=False, trial=ARMS)
    with pytest.raises(SessionError, match="two policies"):
        open_session(cfg, st, backend="sim", mode="execute", out=tmp_path / "y", max_tasks=1,
                     web=False, keyboard=False, trial="reactive")
