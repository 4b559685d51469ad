"""The controller against the UR controller emulator with the real ur_rtde client (separate
process, real time): six pick-and-place tasks with a protective stop in the middle and its
recovery; a connection drop and its recovery. The scenario is ``fast-cell.toml`` (a fast robot
and short operations), so that the real-time runs take seconds."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from runtime.config import load_config
from runtime.controller.session import open_session
from runtime.controller.settings import parse_station
from runtime.dataset import load_dataset, read_events

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

CELL = Path(__file__).with_name("fast-cell.toml")
# the robot link as these tests want it: quick to reconnect, and tolerant of a loaded machine
# (readings stale after 1 s, the link lost after 3 s without data, the controller's own check
# at 1.5 s), so that only the faults a test injects are faults
LINK = {"reconnect_interval_s": 0.2, "connect_timeout_s": 10.0, "stale_after_s": 1.0,
        "lost_after_s": 3.0}


def _station(host: str, cfg):
    return parse_station({"robot": {"host": host, **LINK},
                          "controller": {"robot_stale_s": 1.5}}, "test-station", cfg)


@pytest.fixture
def session(emulator, tmp_path):
    cfg = load_config(CELL)
    station = _station(emulator.host, cfg)
    made = []

    def make(max_tasks: int, **kw):
        s = open_session(cfg, station, backend="emulator", out=tmp_path / "data",
                         max_tasks=max_tasks, web=False, keyboard=False, autostart=True, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def _under_way(emulator, wait_until) -> None:
    """Wait until the emulated robot is well into a motion (its own report, not a sleep)."""
    wait_until(lambda: (st := emulator.control.status())["motion_state"] == "moving"
               and st["motion_progress"] > 0.1, 30, "a motion under way")


def _start(s):
    result = {}

    def run():
        try:
            result["loop"] = s.run()
        except BaseException as e:  # reported by the test
            result["error"] = e

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, result


def test_six_tasks_with_a_protective_stop_and_its_recovery(session, emulator, wait_until,
                                                           tmp_path):
    s = session(6, record_streams=tmp_path / "rec")
    ctl = s.controller
    th, result = _start(s)
    wait_until(lambda: ctl.tasks_done >= 2 and ctl.state == "placing", 90, "third place")
    _under_way(emulator, wait_until)
    emulator.control.protective_stop()
    t_stop = emulator.control.status()["timestamp"]  # the emulated controller's clock
    wait_until(lambda: ctl.state == "paused", 20, "pause on the protective stop")
    assert "protective_stop" in ctl.pause_reasons
    # what was interrupted (almost always the third place; a machine that holds this thread up
    # long enough may let the stop fall into the selection or the pick that follow): nothing
    # moves while paused
    paused_from, task = ctl.transitions[-1]["from"], ctl.task
    # the emulated controller accepts the unlock 0.3 s after the stop, on its own clock
    wait_until(lambda: emulator.control.status()["timestamp"] > t_stop + 0.35, 20,
               "the unlock delay")
    ctl.command("ack", "test")
    wait_until(lambda: ctl.state == paused_from, 30, "resume after the acknowledgement")
    assert ctl.task == task  # the same action continues
    th.join(120)
    assert "error" not in result, result.get("error")
    assert ctl.state == "stopped" and ctl.tasks_done == 6 and ctl.fault_reason is None
    s.close()
    ev = read_events(s.out)
    kinds = [e["kind"] for e in ev]
    assert "protective_stop" in kinds and "recovery" in kinds
    rec = [e for e in ev if e["kind"] == "recovery"]
    assert rec[-1]["result"] == "ok"
    pauses = [e for e in ev if e["kind"] == "transition" and e["to"] == "paused"]
    causes = [p["cause"] for p in pauses]
    assert causes.count("protective_stop") == 1
    # a machine loaded enough to hold the readings up for robot_stale_s adds the lost link's
    # pause (seen at load average 13); each one is restored, and it is the only other cause
    links = causes.count("connection_lost")
    assert len(causes) == 1 + links
    assert len([e for e in ev if e["kind"] == "connection_restored"]) == links
    # the robot really went to each chosen box: the emulator's motion log has the box poses
    boxes = {b.name: b.position_m for b in ctl.cfg.robot.boxes}
    chosen = [e["box_name"] for e in ev if e["kind"] == "decision"]
    assert len(chosen) == 6
    targets = [tuple(round(v, 3) for v in m["target"][:3])
               for m in emulator.control.motion_log() if m["command"] == "moveL"]
    for name in set(chosen):
        assert tuple(round(v, 3) for v in boxes[name]) in targets
    ds = load_dataset(s.out)
    assert len(ds) == ctl.samples > 0
    assert len(set(ds.run)) == 2 + links  # each pause split the recording
    # replayed without the emulator: the recovery (its own thread in real time) comes back at
    # the tick it came back live, so the same events and samples follow
    emulator.stop()
    rep, _ = _run_session(ctl.cfg, s.station, backend="replay", streams=tmp_path / "rec",
                          out=tmp_path / "rep", max_tasks=6, web=False, keyboard=False,
                          autostart=True)
    assert rep.controller.tasks_done == 6 and rep.backend.streams.remaining == 0

    def story(out):  # what happened, without the set-up line and the policy's wall time
        return [{k: v for k, v in e.items() if k != "policy_wall_s"} for e in read_events(out)
                if e["kind"] != "session_start"]

    assert story(tmp_path / "rep") == story(s.out)
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (s.out / "samples.csv").read_text()


def test_a_connection_drop_and_its_recovery(session, emulator, wait_until):
    s = session(4)
    ctl = s.controller
    th, result = _start(s)
    wait_until(lambda: ctl.tasks_done >= 1 and ctl.state == "placing", 60, "second place")
    _under_way(emulator, wait_until)
    t_drop = time.monotonic()  # before the drop: the refusal ends 1 s after this at the soonest
    emulator.control.drop(refuse_s=1.0)
    wait_until(lambda: ctl.state == "paused", 20, "pause on the lost connection")
    assert "connection_lost" in ctl.pause_reasons
    paused_from = ctl.transitions[-1]["from"]
    wait_until(lambda: ctl.state == paused_from, 30, "resume after reconnection")
    assert time.monotonic() - t_drop >= 1.0  # not before the controller took connections again
    th.join(90)
    assert "error" not in result, result.get("error")
    assert ctl.state == "stopped" and ctl.tasks_done == 4 and ctl.fault_reason is None
    s.close()
    ev = read_events(s.out)
    kinds = [e["kind"] for e in ev]
    assert kinds.index("connection_lost") < kinds.index("connection_restored")
    robot_ev = [e["event"] for e in ev if e["kind"] == "robot_event"]
    assert "reconnected" in robot_ev
    resume = [e for e in ev if e["kind"] == "transition" and e["event"] == "resume"]
    assert resume and resume[-1]["cause"] == "connection restored"
    assert len(load_dataset(s.out)) == ctl.samples


def _run_session(cfg, station, **kw):
    """Open a session, run it to its end, close it: (session, loop result)."""
    s = open_session(cfg, station, **kw)
    try:
        res = s.run()
    finally:
        s.close()
    return s, res


def test_a_real_time_session_on_the_real_client_replays_to_the_same_dataset(emulator,
                                                                             tmp_path):
    """Every call the controller made through ur_rtde (and the clock, tracker and buttons) is
    recorded; replayed without the emulator, the controller writes the same samples."""
    from drivers.streams import StreamReplay

    cfg = load_config(CELL)
    station = _station(emulator.host, cfg)
    live, res = _run_session(cfg, station, backend="emulator", out=tmp_path / "live",
                             max_tasks=3, web=False, keyboard=False, autostart=True,
                             record_streams=tmp_path / "rec")
    assert live.controller.tasks_done == 3
    rp = StreamReplay(tmp_path / "rec")
    assert rp.meta["backend"] == "emulator" and rp.meta["realtime"] is True
    assert rp.meta["robot_extras"] == ["recover"] and rp.meta["robot_reconnects_itself"]
    emulator.stop()  # the replay needs no robot
    rep, res2 = _run_session(cfg, station, backend="replay", streams=tmp_path / "rec",
                             out=tmp_path / "rep", max_tasks=3, web=False, keyboard=False,
                             autostart=True)
    assert res2.ticks == res.ticks and rep.backend.streams.remaining == 0
    samples = (tmp_path / "live" / "samples.csv").read_text()
    assert samples.count("\n") > 50
    assert (tmp_path / "rep" / "samples.csv").read_text() == samples


def test_real_time_monte_carlo_decisions_replay_at_their_tick_with_their_rollouts(emulator,
                                                                                   tmp_path):
    """Monte Carlo plans on the worker thread during the pick, for as many ticks as its budget
    takes, and the rollout count it reaches depends on the CPU. The replay takes each decision
    at the tick the recording took it, with the recorded rollout count: the same boxes, the
    same samples."""
    from dataclasses import replace

    from drivers.streams import StreamReplay
    from runtime.collect import collect
    from runtime.learning.train import train_from_dataset

    cfg = load_config(CELL)
    collect(cfg, 15.0, tmp_path / "data", seed=1, progress=False)
    small = replace(cfg, learning=replace(cfg.learning, max_epochs=10, hidden_layers=2,
                                          patience=4))
    train_from_dataset(tmp_path / "data", small, tmp_path / "m", seed=0)
    station = _station(emulator.host, cfg)
    kw = dict(mode="execute", policy="monte-carlo", model_dir=tmp_path / "m",
              mc_budget_s=1.2, max_tasks=4, seed=2, web=False, keyboard=False, autostart=True)
    live, _ = _run_session(cfg, station, backend="emulator", out=tmp_path / "live",
                           record_streams=tmp_path / "rec", **kw)
    assert live.controller.tasks_done == 4 and live.controller.fault_reason is None
    taken = [r["r"] for r in StreamReplay(tmp_path / "rec").records
             if (r["d"], r["m"]) == ("controller", "decision")]
    assert len(taken) == 4 and all(d["info"]["rollouts"] > 0 for d in taken)
    # the budget outlasts the pick: each decision was taken ticks after it was asked for
    assert all(e["t_s"] - e["context_t_s"] >= 1.0 for e in read_events(tmp_path / "live")
               if e["kind"] == "decision")
    emulator.stop()
    rep, _ = _run_session(cfg, station, backend="replay", streams=tmp_path / "rec",
                          out=tmp_path / "rep", **kw)
    assert rep.controller.tasks_done == 4 and rep.backend.streams.remaining == 0

    def picks(out):  # the policy's wall time is the one thing a replay does not repeat
        return [{k: v for k, v in e.items() if k != "policy_wall_s"}
                for e in read_events(out) if e["kind"] == "decision"]

    assert len(picks(tmp_path / "live")) == 4
    assert picks(tmp_path / "rep") == picks(tmp_path / "live")
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "live" / "samples.csv").read_text()
