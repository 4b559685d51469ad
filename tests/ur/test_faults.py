"""Each injected fault ends in the documented driver state and events, without a hang (every
test is time-bounded), and the driver works again once the fault is cleared.

- protective stop: motion FAILED "protective stop"; events protective_stop, program_stopped;
  recover() refuses until unlocked, then restarts the control script.
- emergency stop: motion FAILED "emergency stop"; events emergency_stop, robot_mode POWER_OFF;
  recover() refuses until released and powered on.
- connection drop: LOST, motion FAILED "connection lost", reading connected=False; events
  disconnected, reconnecting, (reconnect_failed,) reconnected; CONNECTED again by itself.
- frozen stream: STALE (read_fresh raises, motions refused), then LOST; reconnect attempts
  fail ("sent nothing") until it thaws, then reconnected.
- program stopped: motion FAILED "program not running"; event program_stopped; recover().
- rejected variable: reconnect attempts fail naming the variable until it is accepted.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from drivers.base import MotionState
from drivers.ur import (
    ConnectionState,
    UREmergencyStopError,
    URProgramNotRunningError,
    URProtectiveStopError,
    URRobotNotReadyError,
    URStaleDataError,
)

pytestmark = pytest.mark.timeout(60)

DOWN = [3.14159, 0.0, 0.0]
A = [0.45, 0.15, 0.2] + DOWN
B = [0.45, -0.15, 0.2] + DOWN


def _kinds(events):
    return [e.kind for e in events]


def _moving(robot, wait_until, target=A, speed=0.05):
    robot.move_l(target, speed, 1.2)
    wait_until(lambda: robot.motion_status().progress > 0.05, 20, "motion under way")


def _works(robot, wait_motion, target=B):
    robot.move_l(target, 0.25, 1.2)
    st = wait_motion(robot)
    assert st.state is MotionState.DONE, st


def _fails_with(robot, wait_until, text):
    st = wait_until(lambda: (s := robot.motion_status()).state is not MotionState.MOVING and s,
                    20, "motion to end")
    assert st.state is MotionState.FAILED and text in st.message, st
    return st


def test_protective_stop(emulator, robot, wait_until, wait_motion, events_until):
    ctl = emulator.control
    robot.poll_events()
    _moving(robot, wait_until)
    ctl.protective_stop()
    _fails_with(robot, wait_until, "protective stop")
    seen = events_until(robot, "program_stopped")
    assert "protective_stop" in _kinds(seen)
    r = robot.read_latest()
    assert r.protective_stop and r.speed_scaling == 0.0 and not r.program_running
    robot.move_l(B, 0.25, 1.2)  # refused at once, not sent
    assert robot.motion_status().state is MotionState.FAILED
    with pytest.raises(URProtectiveStopError, match="protective stop"):
        robot.recover()
    # unlocking through the dashboard is refused for pstop_unlock_delay_s (0.3 s here, 5 s on
    # an e-Series), then works; recover() then restarts the control script
    t_stop = ctl.status()["timestamp"]  # the controller's clock, which the delay is counted on
    with pytest.raises(URProtectiveStopError, match="Cannot unlock"):
        robot.recover(unlock_protective_stop=True)
    wait_until(lambda: ctl.status()["timestamp"] > t_stop + 0.35, 20, "the unlock delay")
    robot.recover(unlock_protective_stop=True)
    seen = events_until(robot, "program_running")
    assert "protective_stop_cleared" in _kinds(seen)
    _works(robot, wait_motion)


def test_protective_stop_unlocked_on_the_pendant(emulator, robot, wait_until, wait_motion,
                                                 events_until):
    emulator.control.protective_stop()
    events_until(robot, "protective_stop")
    emulator.control.unlock_protective_stop()  # the operator, after checking the cell
    events_until(robot, "protective_stop_cleared")
    assert not robot.read_latest().program_running  # unlocking does not restart the program
    robot.recover()
    _works(robot, wait_motion)


def test_emergency_stop(emulator, robot, wait_until, wait_motion, events_until):
    ctl = emulator.control
    robot.poll_events()
    _moving(robot, wait_until)
    ctl.emergency_stop()
    _fails_with(robot, wait_until, "emergency stop")
    seen = events_until(robot, "emergency_stop")
    seen = events_until(robot, "robot_mode", seen=seen)
    assert [e.message for e in seen if e.kind == "robot_mode"] == ["POWER_OFF"]
    with pytest.raises(UREmergencyStopError):
        robot.recover()
    ctl.release_emergency_stop()
    events_until(robot, "emergency_stop_cleared")
    with pytest.raises(URRobotNotReadyError, match="POWER_OFF"):
        robot.recover()
    ctl.power_on()  # on the pendant: power on, release the brakes
    wait_until(lambda: robot.read_latest().robot_mode == 7, 20, "robot running")
    robot.recover()
    _works(robot, wait_motion)


def _controller_runs_on(robot, wait_until, seconds: float) -> None:
    """Wait until the controller's own clock (its timestamp in the stream) has gone on by
    ``seconds``: a count of what the other side did, not a sleep of ours."""
    t0 = robot.read_latest().controller_time_s
    wait_until(lambda: robot.read_latest().controller_time_s >= t0 + seconds, 60,
               f"{seconds} s of the controller's clock")


def test_connection_drop_reconnects_by_itself(emulator, robot, wait_until, wait_motion,
                                              events_until):
    robot.poll_events()
    _moving(robot, wait_until)
    emulator.control.drop()
    _fails_with(robot, wait_until, "connection lost")
    seen = events_until(robot, "reconnected", timeout_s=30)
    assert _kinds(seen)[:2] == ["disconnected", "reconnecting"]
    assert robot.connection_state is ConnectionState.CONNECTED and robot.control_ready
    assert robot.read_latest().connected
    _works(robot, wait_motion)
    scripts = emulator.control.status()["scripts_received"]
    # no leftover reconnect loop of the old interface restarts the program: over the next
    # second of the controller's own clock (500 cycles; two reconnect intervals), counted
    _controller_runs_on(robot, wait_until, 1.0)
    assert emulator.control.status()["scripts_received"] == scripts


def test_connection_down_for_a_while(emulator, robot, wait_until, wait_motion, events_until):
    robot.poll_events()
    emulator.control.drop(refuse_s=1.5)
    seen = events_until(robot, "disconnected")
    wait_until(lambda: not robot.read_latest().connected, 20, "reading marked disconnected")
    with pytest.raises(URStaleDataError):
        robot.read_fresh()
    robot.move_l(B, 0.25, 1.2)
    assert robot.motion_status().state is MotionState.FAILED
    seen = events_until(robot, "reconnected", timeout_s=30, seen=seen)
    assert "reconnect_failed" in _kinds(seen)
    _works(robot, wait_motion)


def test_frozen_stream(emulator, robot_factory, wait_until, wait_motion, events_until,
                       pid_alive):
    ctl = emulator.control
    # stale after 0.25 s (the default), lost after 2 s: a watchdog that a loaded machine holds
    # up for a few hundred ms still sees the stale state on its way to lost
    robot = robot_factory(emulator, stale_after_s=0.25, lost_after_s=2.0)
    robot.poll_events()
    _moving(robot, wait_until)
    old_pid = robot._c.pid
    ctl.freeze()  # sockets stay open, no data: ur_rtde's getters keep the last values
    seen = events_until(robot, "stale", timeout_s=20)
    assert robot.connection_state in (ConnectionState.STALE, ConnectionState.LOST)
    with pytest.raises(URStaleDataError, match="ms old"):
        robot.read_fresh()
    seen = events_until(robot, "disconnected", timeout_s=20, seen=seen)
    _fails_with(robot, wait_until, "connection lost")
    seen = events_until(robot, "reconnect_failed", timeout_s=20, seen=seen)
    assert any("sent nothing" in e.message for e in seen if e.kind == "reconnect_failed")
    ctl.unfreeze()
    events_until(robot, "reconnected", timeout_s=30, seen=seen)
    _works(robot, wait_motion)
    scripts = ctl.status()["scripts_received"]
    _controller_runs_on(robot, wait_until, 1.0)  # 500 of its cycles: no script sent again
    assert ctl.status()["scripts_received"] == scripts
    # the control interface of before the freeze ended with its process when the stream was
    # lost: ur_rtde's own reconnect of it (two receive threads on one socket, which
    # segfaulted the driver's process) never ran; the controller sees the driver's receive
    # and control sessions only
    assert not pid_alive(old_pid) and robot._c.pid != old_pid
    assert robot.stats["control_processes_ended"] >= 1
    assert ctl.status()["sessions"].get("rtde", 0) == 2


@pytest.mark.parametrize("which", ["receiver", "control"])
def test_an_interface_process_that_dies_is_a_lost_connection_and_comes_back(
        emulator, robot, wait_until, wait_motion, events_until, which):
    """A ur_rtde interface's process killed under the driver (out of memory, a crash inside
    ur_rtde): the connection is lost with the cause named, the motion fails, and the driver
    reconnects with new processes by itself."""
    robot.poll_events()
    _moving(robot, wait_until)
    pid = robot._r.pid if which == "receiver" else robot._c.pid
    os.kill(pid, 9)
    seen = events_until(robot, "disconnected", timeout_s=20)
    lost = next(e.message for e in seen if e.kind == "disconnected")
    assert "process ended (killed by signal 9)" in lost, lost
    _fails_with(robot, wait_until, "connection lost")
    events_until(robot, "reconnected", timeout_s=30, seen=seen)
    assert robot._r.pid != pid and robot._c.pid != pid
    _works(robot, wait_motion)


def test_program_stopped(emulator, robot, wait_until, wait_motion, events_until):
    robot.poll_events()
    _moving(robot, wait_until)
    emulator.control.stop_program()  # someone pressed stop on the pendant
    _fails_with(robot, wait_until, "program not running")
    events_until(robot, "program_stopped")
    assert robot.connection_state is ConnectionState.CONNECTED
    robot.recover()
    assert robot.read_latest().program_running
    _works(robot, wait_motion)


class _LaggingView:
    """The real control interface, except that its own view of the script lags ``polls`` calls
    of isProgramRunning() behind (what ur_rtde's separate RTDE connection does under load)."""

    def __init__(self, c, polls: int) -> None:
        self._c, self.polls, self.asked = c, polls, 0

    def isProgramRunning(self) -> bool:  # noqa: N802 - ur_rtde's name
        self.asked += 1
        return self.asked > self.polls and self._c.isProgramRunning()

    def __getattr__(self, name):
        return getattr(self._c, name)


def test_recover_waits_until_the_control_interface_sees_the_script(emulator, robot, wait_until,
                                                                    wait_motion, events_until):
    robot.poll_events()
    emulator.control.stop_program()
    events_until(robot, "program_stopped")
    w = robot._worker
    w.c = lag = _LaggingView(w.c, polls=5)
    robot.recover()
    assert lag.asked == 6  # asked until it said yes, then the motion goes through
    _works(robot, wait_motion)
    emulator.control.stop_program()
    events_until(robot, "program_stopped")
    w.c = _LaggingView(lag._c, polls=10**9)  # never sees it
    with pytest.raises(URProgramNotRunningError, match="control interface does not see"):
        robot.recover(timeout_s=1.0)


def test_variable_rejected_after_a_reconnect(emulator, robot, wait_motion, events_until):
    emulator.control.reject_variable("actual_TCP_pose")
    emulator.control.drop()
    seen = events_until(robot, "reconnect_failed", timeout_s=30)
    failed = [e.message for e in seen if e.kind == "reconnect_failed"]
    assert any("actual_TCP_pose" in m for m in failed), failed
    assert robot.connection_state is ConnectionState.LOST
    emulator.control.accept_variable("actual_TCP_pose")
    events_until(robot, "reconnected", timeout_s=30, seen=seen)
    _works(robot, wait_motion)


def _hold_input_registers(host: str, names: str) -> socket.socket:
    """An RTDE session that claims input registers and then stays silent: what the controller
    keeps of a control interface stuck inside ur_rtde's own reconnect (drivers/ur/client.py),
    or a fieldbus adapter or URCap that writes the same registers."""
    from sim_backends.ur_emulator import protocol as P

    sock = socket.create_connection((host, 30004), timeout=10)
    sock.sendall(P.pack_message(P.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)))
    sock.recv(64)
    sock.sendall(P.pack_message(P.CONTROL_PACKAGE_SETUP_INPUTS, names.encode()))
    reply = sock.recv(256)
    assert reply[3] != 0, "the registers were not free to claim"  # recipe id, 0: refused
    return sock


def test_input_registers_held_by_another_session_the_control_takes_the_other_range(
        emulator, robot_factory, events_until, wait_motion):
    held = _hold_input_registers(emulator.host, "input_int_register_0,input_double_register_0")
    try:
        robot = robot_factory(emulator)  # connects: the lower registers are refused
        assert robot.control_ready
        assert robot.stats["register_range_switches"] == 1
        ev = events_until(robot, "registers_switched", 10)
        assert "24-47" in next(e.message for e in ev if e.kind == "registers_switched")
        refused = [n for n in emulator.control.status()["notes"] if "input setup refused" in n]
        assert refused and "IN_USE" in refused[0]
        # the control script runs on the upper registers: it moves
        pose = list(robot.read_latest().tcp_pose)
        pose[2] += 0.02
        robot.move_l(pose, 0.1, 1.0)
        assert wait_motion(robot).state is MotionState.DONE
        # a reconnect keeps the range that worked
        robot.disconnect()
        robot.connect()
        assert robot.control_ready and robot.stats["register_range_switches"] == 1
    finally:
        held.close()
        robot.disconnect()


def test_after_a_reconnect_registers_held_by_someone_else_the_other_range(
        emulator, robot_factory, pid_alive):
    """The driver's own disposed control interfaces end with their processes (nothing of
    ours can take the registers back), so registers refused on a reconnect are someone
    else's: the other range at the first refusal."""
    robot = robot_factory(emulator)  # on the lower registers
    pid = robot._c.pid
    robot.disconnect()
    assert not pid_alive(pid)
    held = _hold_input_registers(emulator.host, "input_int_register_0")
    try:
        robot.connect()
        assert robot.control_ready and robot.stats["register_range_switches"] == 1
    finally:
        held.close()
        robot.disconnect()


def test_disconnect_during_a_frozen_stream_does_not_hang(emulator, robot, events_until):
    emulator.control.freeze()
    events_until(robot, "disconnected", timeout_s=20)
    # disconnect() returns (its calls into ur_rtde are bounded by reconnect_timeout_s, 3 s
    # here): a bound on hanging, generous for a loaded machine, not a speed
    th = threading.Thread(target=robot.disconnect, daemon=True)
    th.start()
    th.join(30)
    assert not th.is_alive(), "disconnect() hangs on a frozen stream"
    assert robot.connection_state is ConnectionState.DISCONNECTED


@pytest.mark.slow  # ~10 s: ur_rtde's own 2.5 s timeouts, and the abandoned call's bound
def test_reconnect_that_never_returns_is_abandoned(free_host):
    """After a drop the controller answers the watchdog's small probe recipe but hangs half-way
    (handshake, no data) for the driver's full recipe: ur_rtde's reconnect() would block
    forever. The driver must not hang: each attempt's new receiver process gets no data and is
    ended, it reports reconnect_failed and stays LOST.

    Once the controller answers again, the driver reconnects and moves (an abandoned control
    connection that kept the RTDE input registers would send it to the other range:
    test_input_registers_held_by_another_session_the_control_takes_the_other_range).

    Runs in a child process (tests/ur/hung_reconnect_child.py): a ur_rtde call abandoned
    inside the C++ library has crashed the test process when it resumed."""
    child = Path(__file__).with_name("hung_reconnect_child.py")
    out = subprocess.run([sys.executable, str(child), free_host], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, f"no report from the child: {out.stdout[-2000:]} {out.stderr[-2000:]}"
    report = json.loads(lines[-1][len("RESULT "):])
    assert "reconnect_failed" in report["events"]
    # each attempt's new receiver got no data (its constructor gave up, or it was bounded),
    # and was ended with its process
    assert any("no data" in m or "timeout connecting" in m for m in report["failures"]), \
        report["failures"]
    assert report["receiver_processes_ended"] >= 2
    assert report["lost"]
    assert report["control_ready"] and report["moved"]  # recovered once the controller answers
