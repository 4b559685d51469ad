"""Child process of tests/ur/test_faults.py::test_reconnect_that_never_returns_is_abandoned.

A controller that handshakes but never sends data: ur_rtde's reconnect() blocks forever
against it (the driver no longer calls it: each reconnect is a new receiver process, bounded).
The scenario runs in a process of its own (when the driver still abandoned calls inside the
C++ library, one crashed the process when it resumed) and reports what the driver did as JSON
lines on stdout. It leaves with os._exit so that no destructor runs.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from drivers.base import MotionState  # noqa: E402
from drivers.ur import ConnectionState, URRobot, URRobotConfig  # noqa: E402
from sim_backends.ur_emulator.process import EmulatorProcess  # noqa: E402


def main(host: str) -> None:
    emu = EmulatorProcess(host, scenario="paper-real-calm").start()
    robot = URRobot(URRobotConfig(host=host, reconnect_interval_s=0.2, probe_timeout_s=0.5,
                                  reconnect_timeout_s=5.0, connect_timeout_s=2.0))
    robot.connect()
    emu.control.freeze_new(unless_recipe=["timestamp"])
    emu.control.drop()
    seen: list = []
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not any(e.kind == "reconnect_failed" for e in seen):
        seen += robot.poll_events()
        time.sleep(0.05)
    lost = robot.connection_state is ConnectionState.LOST
    # the controller comes back: new connections get data again. The abandoned reconnect is
    # still inside ur_rtde, its session holding the input registers 0-23
    emu.control.unfreeze()
    moved, deadline = False, time.monotonic() + 60.0
    while time.monotonic() < deadline and not robot.control_ready:
        seen += robot.poll_events()
        time.sleep(0.05)
    if robot.control_ready:
        pose = list(robot.read_latest().tcp_pose)
        pose[2] += 0.01
        robot.move_l(pose, 0.1, 1.0)
        while time.monotonic() < deadline and robot.motion_status().state is MotionState.MOVING:
            time.sleep(0.05)
        moved = robot.motion_status().state is MotionState.DONE
    seen += robot.poll_events()
    status = emu.control.status()
    print("RESULT " + json.dumps({
        "events": [e.kind for e in seen],
        "abandoned_calls": robot.stats["abandoned_calls"],
        "failures": [e.message for e in seen if e.kind == "reconnect_failed"],
        "receiver_processes_ended": robot.stats["receiver_processes_ended"],
        "lost": lost,
        "control_ready": robot.control_ready, "moved": moved,
        "register_range_switches": robot.stats["register_range_switches"],
        "refused_notes": sum("input setup refused" in n for n in status.get("notes", [])),
    }), flush=True)
    emu.stop()
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1])
