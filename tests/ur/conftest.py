"""Fixtures for the UR driver and emulator tests.

``emulator_factory(*args)`` starts a UR controller emulator process on its own loopback address
(127.<pid-derived>.x.y, so test sessions and tests can run side by side; port 30004 is fixed
in ur_rtde) and always stops it after the test, even when the test fails or times out (the
emulator also exits when this process dies). ``robot_factory(emu, **cfg)`` connects a
``URRobot`` to it with test-friendly timings and always disconnects it.
"""

from __future__ import annotations

import itertools
import os
import time

import pytest

from drivers.ur import URRobot, URRobotConfig
from sim_backends.ur_emulator.process import EmulatorProcess, free_loopback_host

_counter = itertools.count()
_SECOND_OCTET = 100 + os.getpid() % 120


def next_address() -> str:
    """A loopback address nobody listens on (port 30004), never one handed out before in this
    session (the counter only moves forward)."""
    return free_loopback_host(_SECOND_OCTET, itertools.islice(_counter, 500))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture
def pid_alive():
    """``pid_alive(pid)``: whether process ``pid`` still exists (an interface's process,
    drivers/ur/remote.py, once the driver has ended it: False)."""
    return _pid_alive


@pytest.fixture
def free_host() -> str:
    """A loopback address where nothing listens (a controller that is not there)."""
    return next_address()


@pytest.fixture
def emulator_factory():
    started: list[EmulatorProcess] = []

    def start(*args: str, controller_version: str = "5.15.0.0") -> EmulatorProcess:
        emu = EmulatorProcess(next_address(), scenario="paper-real-calm",
                              controller_version=controller_version,
                              extra_args=list(args))
        started.append(emu)
        return emu.start()

    yield start
    for emu in started:
        emu.stop()


@pytest.fixture
def emulator(emulator_factory) -> EmulatorProcess:
    """An e-Series (5.15, 500 Hz) emulator, quick to unlock protective stops."""
    return emulator_factory("--pstop-unlock-delay-s", "0.3")


# Quick to retry, tolerant of a loaded machine: a reading counts as stale after 1 s and the
# link as lost after 3 s without data (a busy machine can hold the client's threads up for a
# few hundred ms, which must not look like a fault), and a call into ur_rtde is abandoned only
# after 10 s (an abandoned call can crash the process when it resumes: only a call that really
# hangs should be, tests/ur/test_faults.py::test_reconnect_that_never_returns_is_abandoned).
# Tests of those limits set their own.
FAST = dict(reconnect_interval_s=0.2, probe_timeout_s=0.5, reconnect_timeout_s=10.0,
            connect_timeout_s=10.0, stale_after_s=1.0, lost_after_s=3.0)


@pytest.fixture
def robot_factory():
    robots: list[URRobot] = []

    def make(emu: EmulatorProcess, connect: bool = True, **fields) -> URRobot:
        cfg = URRobotConfig(host=emu.host, **{**FAST, **fields})
        robot = URRobot(cfg)
        robots.append(robot)
        if connect:
            robot.connect()
        return robot

    yield make
    for r in robots:
        r.disconnect()


@pytest.fixture
def robot(emulator, robot_factory) -> URRobot:
    return robot_factory(emulator)


@pytest.fixture
def settled(wait_until):
    """``settled(robot)``: wait until the robot's newest reading is from after the emulator's
    last motion ended, and return it. The motion's end reaches the driver on the control
    interface's connection, the pose on the receive interface's: on a loaded machine the
    reading can come later than the "done"."""
    from sim_backends.ur_emulator.process import EmulatorControl

    def wait(robot: URRobot, timeout_s: float = 30.0):
        ctl = EmulatorControl(robot.host)  # every test emulator's control port: 30100
        try:
            log = ctl.motion_log()
        finally:
            ctl.close()
        end = log[-1]["end_timestamp"] if log else None
        if end is None:  # nothing ended there (no motion, or one the controller aborted)
            return robot.read_latest()
        return wait_until(lambda: (r := robot.read_latest()).controller_time_s >= end and r,
                          timeout_s, "a reading from after the motion")

    return wait


@pytest.fixture
def wait_motion(wait_until, settled):
    """Wait until the robot's motion is no longer MOVING and a reading from after its end has
    arrived; returns the final status."""
    from drivers.base import MotionState

    def wait(robot: URRobot, timeout_s: float = 30.0):
        st = wait_until(lambda: (s := robot.motion_status()).state is not MotionState.MOVING
                        and s, timeout_s, "motion to end")
        settled(robot, timeout_s)
        return st

    return wait


@pytest.fixture
def events_until(wait_until):
    """Collect a robot's events until one of ``kind`` arrives; returns all collected."""

    def collect(robot: URRobot, kind: str, timeout_s: float = 30.0, seen: list | None = None):
        seen = [] if seen is None else seen

        deadline = time.monotonic() + timeout_s
        while True:
            seen.extend(robot.poll_events())
            if any(e.kind == kind for e in seen):
                return seen
            if time.monotonic() > deadline:
                raise AssertionError(f"no {kind!r} event within {timeout_s} s; got "
                                     f"{[(e.kind, e.message) for e in seen]}")
            time.sleep(0.005)

    return collect
