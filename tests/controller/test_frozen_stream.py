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
    assert len(load_dataset(ctl.recorder.dir)) == ctl.samples
