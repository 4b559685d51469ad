"""Each fault and its recovery, on the simulated cell through its fault-injection API."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.dataset import load_dataset, read_events
from runtime.scheduling.base import Decision


def _placing_midway(ctl, h):
    h.run_until(ctl, lambda: ctl.state == "placing")
    h.step(ctl, 20)
    assert ctl.state == "placing"


@pytest.mark.parametrize("kind", ["protective_stop", "emergency_stop"])
def test_a_safety_stop_pauses_until_released_and_acknowledged(make_session, h, kind):
    s = make_session(max_tasks=3, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    _placing_midway(ctl, h)
    task, box = ctl.task, ctl.decision.action
    getattr(cell, f"inject_{kind}")()
    h.step(ctl)
    assert ctl.state == "paused" and kind in ctl.pause_reasons
    assert h.events(ctl, "transition")[-1]["cause"] == kind
    samples = ctl.samples
    pos = cell.robot.pos.copy()
    h.step(ctl, 50)
    assert np.allclose(cell.robot.pos, pos) and ctl.samples == samples  # no motion, no samples
    ctl.command("ack", "test")  # refused: the stop is still active
    h.step(ctl, 5)
    assert ctl.state == "paused"
    assert "still active" in h.events(ctl, "command_refused")[-1]["reason"]
    getattr(cell, f"release_{kind}")()
    h.step(ctl, 50)
    assert ctl.state == "paused"  # released, but the operator has not acknowledged
    ctl.command("resume", "test")
    h.step(ctl)
    assert ctl.state == "placing" and ctl.task == task and ctl.decision.action == box
    assert "acknowledged" in h.events(ctl, "transition")[-1]["cause"]
    h.run_until(ctl, lambda: ctl.finished)
    assert ctl.tasks_done == 3 and ctl.fault_reason is None
    ctl.recorder.drain()  # the rows given so far written by its thread
    ds = load_dataset(ctl.recorder.dir)
    assert len(ds) == ctl.samples
    assert len(set(ds.run)) == 2  # the pause split the recording into two runs


def test_a_lost_connection_pauses_reconnects_and_resumes_only_when_fresh(make_session, h):
    s = make_session(h.station(fresh_s=1.0, reconnect_interval_s=1.0), max_tasks=3,
                     autostart=True)
    ctl, cell = s.controller, s.backend.sim
    _placing_midway(ctl, h)
    cell.drop_connection(down_s=4.0)
    t_drop = ctl.now_s
    h.step(ctl)
    assert ctl.state == "paused" and "connection_lost" in ctl.pause_reasons
    h.run_until(ctl, lambda: ctl.state == "placing", max_s=30, what="automatic resume")
    attempts = h.events(ctl, "reconnect_attempt")
    assert attempts[0]["result"].startswith("failed") and attempts[-1]["result"] == "connected"
    restored = h.events(ctl, "connection_restored")[-1]["t_s"]
    # reconnected after the link came back, resumed only after fresh_s of fresh readings
    assert restored >= t_drop + 4.0 + 1.0 - 1e-6
    assert h.events(ctl, "transition")[-1]["cause"] == "connection restored"
    h.run_until(ctl, lambda: ctl.finished)
    assert ctl.tasks_done == 3 and ctl.fault_reason is None
    ctl.recorder.drain()  # the rows given so far written by its thread
    assert len(load_dataset(ctl.recorder.dir)) == ctl.samples


def test_a_connection_lost_during_an_operator_pause_keeps_it_paused(make_session, h):
    s = make_session(h.station(fresh_s=0.5, reconnect_interval_s=0.5), max_tasks=2,
                     autostart=True)
    ctl, cell = s.controller, s.backend.sim
    _placing_midway(ctl, h)
    ctl.command("pause", "test")
    h.step(ctl)
    cell.drop_connection(down_s=1.0)
    h.step(ctl, 40)
    assert ctl.state == "paused" and ctl.pause_reasons == {"operator"}
    ctl.command("resume", "test")
    h.step(ctl)
    assert ctl.state == "placing"


def test_a_lost_human_warns_and_the_scheduler_falls_back(make_session, h, cfg):
    s = make_session(max_tasks=3, autostart=True, mode="execute", policy="reactive")
    ctl, cell = s.controller, s.backend.sim
    h.run_until(ctl, lambda: ctl.state == "picking")
    cell.hide_human()
    h.step(ctl)
    assert "human" in ctl.warnings and "fallback" in ctl.warnings["human"]
    assert "human" in ctl.snapshot()["warnings"]
    h.run_until(ctl, lambda: ctl.tasks_done == 1)
    d = h.events(ctl, "decision")[-1]
    assert d["human_fresh"] is False
    # reactive without x_h and without a learned goal table: its documented round-robin
    assert d["fallback"].startswith("round-robin")
    ctl.recorder.drain()  # the rows given so far written by its thread
    samples = load_dataset(ctl.recorder.dir)
    assert np.isnan(samples.x_h[-1]).all()  # no invented human position in the data
    cell.hide_human(False)
    h.step(ctl)
    assert "human" not in ctl.warnings
    assert h.events(ctl, "warning_cleared")[-1]["warning"] == "human"


class NeedsHuman:
    """A policy that cannot decide without a human estimate (raises)."""

    name = "needs-human"
    decide_at = "end_of_pick"

    def select(self, ctx):
        if ctx.x_h is None:
            raise ValueError("no x_h")
        return Decision(ctx.available[0])


def test_the_controller_falls_back_when_a_policy_cannot_decide_without_the_human(
        make_session, h):
    s = make_session(max_tasks=2, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    ctl.stage_policy(NeedsHuman(), mode="execute")
    cell.hide_human()
    h.run_until(ctl, lambda: ctl.tasks_done == 1)
    d = h.events(ctl, "decision")[-1]
    assert d["policy"] == "needs-human" and d["fallback"].startswith("furthest from goal")
    mu = ctl.goal_table.mu[ctl.h_op if ctl.h_op is not None else 0]
    assert d["box"] == int(np.argmax(np.linalg.norm(ctl.geo.boxes - mu, axis=1)))
    assert ctl.state != "faulted"


def test_a_motion_that_does_not_finish_faults_and_reset_recovers(make_session, h):
    s = make_session(max_tasks=2, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    _placing_midway(ctl, h)
    cell.stall_robot()
    h.run_until(ctl, lambda: ctl.state == "faulted", max_s=120, what="motion timeout")
    assert ctl.fault_reason.startswith("motion timeout: place")
    cell.stall_robot(False)
    ctl.command("ack", "test")
    h.step(ctl)
    assert ctl.state == "idle"
    ctl.command("start", "test")
    h.run_until(ctl, lambda: ctl.finished, what="shift after reset")
    assert ctl.tasks_done == 2
    kinds = [e["kind"] for e in h.events(ctl)]
    assert "fault" in kinds


def test_time_held_by_the_safety_system_is_not_a_motion_timeout(make_session, h):
    s = make_session(h.station(motion_timeout_max_s=10_000), max_tasks=1, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    _placing_midway(ctl, h)
    cell.robot.speed_slider = 0.0  # the robot reports s x slider = 0: held, not stuck
    h.step(ctl, 3000)  # five minutes
    assert ctl.state == "placing"
    cell.robot.speed_slider = 1.0
    h.run_until(ctl, lambda: ctl.finished)
    assert ctl.fault_reason is None


def test_a_policy_error_faults_with_its_reason(make_session, h):
    class Broken:
        name = "broken"
        decide_at = "end_of_pick"

        def select(self, ctx):
            raise RuntimeError("bad weights")

    s = make_session(max_tasks=2, autostart=True)
    ctl = s.controller
    ctl.stage_policy(Broken(), mode="execute")
    h.run_until(ctl, lambda: ctl.state == "faulted")
    assert "bad weights" in ctl.fault_reason
    assert h.events(ctl, "fault")[-1]["reason"] == ctl.fault_reason


def test_a_crash_in_a_tick_is_recorded_and_loses_no_sample(make_session, h):
    from runtime.controller.loop import run_loop

    s = make_session(max_tasks=50, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    real = cell.robot.read_latest
    calls = {"n": 0}

    def failing():
        calls["n"] += 1
        if calls["n"] > 2000:
            raise KeyError("driver bug")
        return real()

    cell.robot.read_latest = failing
    with pytest.raises(KeyError):
        run_loop(ctl)
    recorded = ctl.samples
    s.close()
    ds = load_dataset(s.out)
    assert len(ds) == recorded > 1000
    ev = read_events(s.out)
    crash = [e for e in ev if e["kind"] == "crash"]
    assert len(crash) == 1 and "driver bug" in crash[0]["error"]
    assert ev[-1]["kind"] == "transition" and ev[-1]["to"] == "faulted"


@pytest.mark.parametrize("why", ["readings are stale", "connection lost (no RTDE data for 1.2 s)"])
def test_a_motion_failed_for_the_link_pauses_even_when_the_link_is_back(make_session, h, why):
    """The UR driver refuses a motion while its readings are stale and fails one when the link
    is lost; on a loaded machine the tick that sees it can come when the readings are fresh
    again (measured under load: a 260 ms gap, then fresh). That is the lost link's pause, which
    resumes the same motion after fresh_s, not a fault."""
    from drivers.base import MotionState, MotionStatus

    s = make_session(h.station(fresh_s=0.5), max_tasks=2, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    _placing_midway(ctl, h)
    task = ctl.task
    real = cell.robot.motion_status
    once = [MotionStatus(MotionState.FAILED, 0.4, None, why)]
    cell.robot.motion_status = lambda: once.pop() if once else real()
    h.step(ctl)
    assert ctl.state == "paused" and ctl.pause_reasons == {"connection_lost"}
    assert h.events(ctl, "connection_lost")
    h.run_until(ctl, lambda: ctl.state == "placing", max_s=5, what="the resume")
    assert ctl.task == task and h.events(ctl, "transition")[-1]["cause"] == "connection restored"
    h.run_until(ctl, lambda: ctl.finished)
    assert ctl.tasks_done == 2 and ctl.fault_reason is None
