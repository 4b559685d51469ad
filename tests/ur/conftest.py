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


FAST = dict(reconnect_interval_s=0.2, probe_timeout_s=0.5, reconnect_timeout_s=3.0,
            connect_timeout_s=3.0)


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
def wait_motion(wait_until):
    """Wait until the robot's motion is no longer MOVING; returns the final status."""
    from drivers.base import MotionState

    def wait(robot: URRobot, timeout_s: float = 10.0):
        st = wait_until(lambda: (s := robot.motion_status()).state is not MotionState.MOVING
                        and s, timeout_s, "motion to end")
        return st

    return wait


@pytest.fixture
def events_until(wait_until):
    """Collect a robot's events until one of ``kind`` arrives; returns all collected."""

    def collect(robot: URRobot, kind: str, timeout_s: float = 10.0, seen: list | None = None):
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
