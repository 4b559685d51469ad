"""The state machine's declaration and its transitions on the simulated cell."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.base import ButtonEvent
from runtime.controller.machine import CellMachine
from runtime.dataset import load_dataset

REQUIRED = {"idle", "homing", "picking", "selecting", "placing", "waiting_for_boxes", "paused",
            "faulted", "stopped"}


def test_states_are_declared_as_class_attributes():
    ids = {s.id for s in CellMachine.states}
    assert REQUIRED <= ids
    assert CellMachine.initial_state.id == "idle"
    assert [s.id for s in CellMachine.final_states] == ["stopped"]
    for name in REQUIRED:
        assert getattr(CellMachine, name).id == name


def test_a_task_goes_through_the_states_in_order_each_with_a_cause(make_session, h):
    s = make_session(max_tasks=3, autostart=True)
    ctl = s.controller
    h.run_until(ctl, lambda: ctl.finished, what="end of 3 tasks")
    seq = [(t["from"], t["to"]) for t in h.events(ctl, "transition")]
    assert seq[:6] == [("idle", "homing"), ("homing", "picking"), ("picking", "selecting"),
                       ("selecting", "placing"), ("placing", "picking"),
                       ("picking", "selecting")]
    assert seq[-1] == ("placing", "stopped")
    assert all(t["cause"] for t in h.events(ctl, "transition"))
    assert ctl.tasks_done == 3
    ends = h.events(ctl, "task_end")
    assert [e["task"] for e in ends] == [0, 1, 2]
    assert all(e["exec_time_s"] > 0 for e in ends)


def test_start_waits_for_the_operator_and_a_ready_robot(make_session, h):
    s = make_session(max_tasks=1)
    ctl, cell = s.controller, s.backend.sim
    h.step(ctl, 5)
    assert ctl.state == "idle"  # no autostart: nothing moves until start
    cell.inject_protective_stop()
    h.step(ctl)
    ctl.command("start", "test")
    h.step(ctl)
    assert ctl.state == "idle"
    refused = h.events(ctl, "command_refused")
    assert refused and "protective_stop" in refused[-1]["reason"] + str(ctl.pause_reasons)
    cell.release_protective_stop()
    ctl.command("ack", "test")
    h.step(ctl)
    ctl.command("start", "test")
    h.step(ctl)
    assert ctl.state == "homing"


def test_guards_have_no_side_effects(make_session, h):
    s = make_session(max_tasks=5, autostart=True)
    ctl = s.controller
    h.run_until(ctl, lambda: ctl.state == "placing")
    guards = ["robot_ready", "decision_ready", "shift_complete", "boxes_all_full",
              "pause_cleared", "paused_homing", "paused_picking", "paused_selecting",
              "paused_placing", "paused_waiting_for_boxes"]
    before = ctl.snapshot()
    values = {g: getattr(ctl, g)() for g in guards}
    for _ in range(3):
        assert {g: getattr(ctl, g)() for g in guards} == values
    assert ctl.snapshot() == before


def test_stop_stops_the_robot_at_once(make_session, h):
    s = make_session(max_tasks=10, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    h.run_until(ctl, lambda: ctl.state == "placing")
    h.step(ctl, 5)
    ctl.command("stop", "test")
    h.step(ctl)
    assert ctl.state == "stopped" and ctl.finished
    pos = cell.robot.pos.copy()
    for _ in range(20):
        cell.step()
    assert np.allclose(cell.robot.pos, pos)  # the motion was stopped, not left running


def test_finish_ends_the_shift_at_the_task_boundary(make_session, h):
    s = make_session(autostart=True)
    ctl = s.controller
    h.run_until(ctl, lambda: ctl.state == "placing")
    ctl.command("finish", "test")
    h.run_until(ctl, lambda: ctl.finished, what="finish")
    assert ctl.tasks_done == 1
    assert h.events(ctl, "transition")[-1]["from"] == "placing"


@pytest.mark.parametrize("replacement", ["timer", "button"])
def test_variant_2_waits_for_the_boxes_to_be_replaced(make_session, h, cfg, replacement):
    cfg2 = cfg.with_variant(2)
    capacity = sum(b.capacity for b in cfg2.robot.boxes)
    s = make_session(cfg2, h.station(box_replacement=replacement), max_tasks=capacity + 2,
                     autostart=True)
    ctl = s.controller
    h.run_until(ctl, lambda: ctl.state == "waiting_for_boxes", max_s=3000)
    assert ctl.tasks_done == capacity and ctl.boxes.all_full
    t0 = ctl.now_s
    if replacement == "timer":
        h.run_until(ctl, lambda: ctl.state == "picking")
        assert ctl.now_s - t0 == pytest.approx(cfg2.box_replace_s, abs=2 * ctl.tick_s)
    else:
        h.step(ctl, round(3 * cfg2.box_replace_s / ctl.tick_s))
        assert ctl.state == "waiting_for_boxes"  # never by itself on hardware
        s.backend.sim.buttons.push(ButtonEvent(ctl.now_s, "boxes_replaced", "test"))
        h.step(ctl)
        assert ctl.state == "picking"
    assert not ctl.boxes.fill.any()
    h.run_until(ctl, lambda: ctl.finished, max_s=600)
    assert ctl.tasks_done == capacity + 2
    # the wait is recorded (g_r stays the pick point), as the episode recorder does
    ctl.recorder.drain()  # the rows given so far written by its thread
    ds = load_dataset(ctl.recorder.dir)
    assert len(ds) == ctl.samples


def test_every_task_boundary_can_switch_policy_without_restart(make_session, h, cfg):
    from runtime.scheduling import make_policy

    s = make_session(max_tasks=6, autostart=True)
    ctl = s.controller
    h.run_until(ctl, lambda: ctl.tasks_done == 2 and ctl.state == "picking")
    ticks = ctl.ticks
    ctl.stage_policy(make_policy("round-robin", cfg), mode="execute", label="rr")
    h.run_until(ctl, lambda: ctl.finished)
    assert ctl.ticks > ticks  # the same controller kept running
    dec = h.events(ctl, "decision")
    assert [d["policy"] for d in dec[:3]] == ["random"] * 3  # the task under way kept its policy
    assert [d["policy"] for d in dec[3:]] == ["round-robin"] * 3
    boxes = [d["box"] for d in dec[3:]]
    assert boxes == [(boxes[0] + k) % 4 for k in range(3)]
    sw = h.events(ctl, "policy_switched")
    assert len(sw) == 1 and sw[0]["mode"] == "execute"
    assert ctl.mode == "execute"


def test_samples_are_recorded_at_10_hz_in_the_recording_states(make_session, h):
    s = make_session(max_tasks=4, autostart=True)
    ctl = s.controller
    h.run_until(ctl, lambda: ctl.finished)
    ctl.recorder.drain()  # the rows given so far written by its thread
    ds = load_dataset(ctl.recorder.dir)
    assert len(ds) == ctl.samples > 0
    assert np.allclose(np.diff(ds.t_s), 0.1, atol=1e-6)  # one continuous run: no gaps
    assert set(ds.run) == {ds.run[0]}
    # g_r is the pick point during picks and a box during places
    goals = {tuple(np.round(g, 3)) for g in ds.g_r}
    allowed = {tuple(np.round(b.position_m, 3)) for b in ctl.cfg.robot.boxes}
    allowed.add(tuple(np.round(ctl.cfg.robot.pick_position_m, 3)))
    assert goals <= allowed and len(goals) >= 2


def test_ticks_stay_on_the_grid_late_in_a_long_shift(make_session, h):
    """Far into a shift (t = 100000 s) the loop still ticks exactly every 0.1 s: no tick is
    repeated or skipped by accumulated rounding of the tick time."""
    from runtime.controller.loop import run_loop

    s = make_session(max_tasks=1000, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    cell.tick = 1_000_000
    cell.t_s = cell.tick * cell.dt_s
    ctl.now_s = cell.t_s
    run_loop(ctl, max_time_s=600.0)
    ctl.recorder.drain()  # the rows given so far written by its thread
    ds = load_dataset(ctl.recorder.dir)
    assert ds.t_s[0] > 99_999
    assert len(ds) == ctl.samples > 5000
    d = np.diff(ds.t_s)
    assert np.abs(d - 0.1).max() < 1e-6


def test_decisions_run_off_the_tick_in_real_time():
    """In real time a slow policy (Monte Carlo) runs in a worker thread: the controller keeps
    ticking and takes the result when it is there; a quick one is taken at once."""
    import threading

    from runtime.controller.planner import DecisionRunner
    from runtime.scheduling.base import BoxState, Decision, DecisionContext

    gate = threading.Event()

    class Slow:
        name = "slow"

        def select(self, ctx):
            gate.wait(10)
            return Decision(2)

    class Quick:
        name = "quick"

        def select(self, ctx):
            return Decision(1)

    ctx = DecisionContext(0.0, np.zeros(3), None, 0, BoxState(np.array([3, 3, 3]), 1),
                          np.zeros((3, 3)), np.zeros(3))
    r = DecisionRunner(threaded=True)
    r.start(Slow(), ctx)
    assert r.pending and r.poll() is None  # not blocked: no result yet
    gate.set()
    deadline = time.monotonic() + 30
    while (d := r.poll()) is None and time.monotonic() < deadline:
        threading.Event().wait(0.005)
    assert d is not None and d.action == 2 and not r.pending
    # a quick policy is taken within the quick wait: start() waits for it up to
    # quick_wait_s (5 ms by default; here long enough for a loaded machine to run the thread)
    q = DecisionRunner(threaded=True, quick_wait_s=30.0)
    q.start(Quick(), ctx)
    assert q.poll().action == 1
    gate.clear()
    r.start(Slow(), ctx)
    r.cancel()  # a decision no longer wanted: its result is dropped
    gate.set()
    assert r.poll() is None and not r.pending
