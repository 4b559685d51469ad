"""A frozen robot stream (found by the real-time soak, bench/realtime_cell.py --soak): the UR
driver refuses to start a motion on readings older than its stale_after_s (0.25 s) before its
watchdog calls the connection lost (1 s), so the controller sees a failed motion while the
link still looks up. That is a lost connection (a pause that clears after fresh readings),
not a fault that needs the operator's reset."""

from __future__ import annotations

import dataclasses

from drivers.base import DeviceError, MotionState
from runtime.dataset import load_dataset


def test_a_motion_refused_on_a_frozen_stream_pauses_and_resumes(make_session, h):
    s = make_session(h.station(fresh_s=0.5), max_tasks=3, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    robot = cell.robot
    h.run_until(ctl, lambda: ctl.state == "placing")
    real_move_l = robot.move_l

    def move_l(pose, speed, accel):  # the driver's rule: no motion on stale readings
        if robot.frozen is not None and cell.t_s - robot.frozen.t_s > 0.25:
            robot._state = MotionState.FAILED
            return
        real_move_l(pose, speed, accel)

    robot.move_l = move_l
    real_connect, hold = robot.connect, [True]

    def connect():  # reconnecting does not help while the controller's stream is frozen
        if hold[0]:
            raise DeviceError("the controller sends no data (frozen)")
        real_connect()

    robot.connect = connect
    # the stream freezes (readings stay "connected" and stop advancing) during the place
    robot.frozen = dataclasses.replace(robot.read_latest())
    h.run_until(ctl, lambda: ctl.state != "placing" or ctl.fault_reason is not None, max_s=60,
                what="the frozen stream to show")
    assert ctl.fault_reason is None, ctl.fault_reason
    assert ctl.state == "paused" and "connection_lost" in ctl.pause_reasons
    h.step(ctl, 10)
    assert ctl.state == "paused"  # no fresh readings yet
    hold[0] = False  # the stream comes back
    h.run_until(ctl, lambda: ctl.state != "paused", max_s=30, what="the resume")
    h.run_until(ctl, lambda: ctl.finished)
    assert ctl.tasks_done == 3 and ctl.fault_reason is None
    ctl.recorder.drain()  # the rows given so far written by its thread
    assert len(load_dataset(ctl.recorder.dir)) == ctl.samples


def test_a_motion_refused_for_the_link_on_fresh_readings_is_a_pause(make_session, h):
    """On a loaded PC the driver's watchdog can still call the readings stale for a moment
    after fresh ones arrived again (its state lags): the refusal's reason says it is the
    link, and the controller pauses and retries instead of faulting."""
    s = make_session(h.station(fresh_s=0.3), max_tasks=2, autostart=True)
    ctl, robot = s.controller, s.backend.sim.robot
    h.run_until(ctl, lambda: ctl.state == "placing")
    real_move_l, refused = robot.move_l, []

    def move_l(pose, speed, accel):
        if not refused:  # once: the driver's state lags behind its fresh readings
            refused.append(ctl.now_s)
            robot._state, robot._message = MotionState.FAILED, "readings are stale"
            return
        real_move_l(pose, speed, accel)

    robot.move_l = move_l
    h.run_until(ctl, lambda: refused and ctl.state != "placing", max_s=60, what="the refusal")
    assert ctl.fault_reason is None and ctl.state == "paused"
    assert "connection_lost" in ctl.pause_reasons
    h.run_until(ctl, lambda: ctl.finished, max_s=600, what="the end of the shift")
    assert ctl.tasks_done == 2 and ctl.fault_reason is None
