"""The emulator as a program: the `hrc-cell emulator` command, its start-up errors, the walking
operator, and the EmulatedHuman that the `emulator` backend uses."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from drivers.base import TrackStatus
from runtime.config import load_scenario
from sim_backends.ur_emulator import EmulatedHuman, EmulatorControl

pytestmark = pytest.mark.timeout(60)


def _run_cli(*args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "runtime.cli", "emulator", *args],
                          capture_output=True, text=True, timeout=timeout_s)


def test_hrc_cell_emulator_command_serves_until_terminated(free_host):
    p = subprocess.Popen([sys.executable, "-m", "runtime.cli", "emulator", "--host", free_host,
                          "--control-port", "30111"], stdout=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert line.startswith("READY ")
        ready = json.loads(line[6:])
        assert ready["host"] == free_host and ready["frequency_hz"] == 500.0
        ctl = EmulatorControl(free_host, 30111)
        assert ctl.status()["robot_mode_name"] == "RUNNING"
        ctl.close()
    finally:
        p.terminate()
        assert p.wait(10) == 0


def test_start_up_errors_are_clear(free_host):
    r = _run_cli("--host", free_host, "--tcp-offset", "1,2")
    assert r.returncode == 2 and "--tcp-offset: expected 6 numbers" in r.stderr
    r = _run_cli("--host", free_host, "--scenario", "/nonexistent/cell.toml")
    assert r.returncode == 2 and "/nonexistent/cell.toml" in r.stderr
    r = _run_cli("--host", free_host, "--controller-version", "five")
    assert r.returncode == 2 and "--controller-version" in r.stderr


def test_a_second_emulator_on_the_same_address_is_refused(emulator):
    r = _run_cli("--host", emulator.host)
    assert r.returncode == 3 and f"cannot listen on {emulator.host}:" in r.stderr


def test_walking_operator_mode(emulator_factory, wait_until):
    emu = emulator_factory("--human", "walk", "--seed", "3")
    st = emu.control.status()
    assert st["human_mode"] == "walk"
    p0 = np.array(st["human_position_m"])
    # at least the working jitter moves the centroid, by itself
    wait_until(lambda: not np.array_equal(p0, emu.control.status()["human_position_m"]), 20,
               "the walking operator to move")


def test_emulated_human_feeds_the_emulator(emulator, wait_until):
    cfg = load_scenario("paper-real-calm")
    # short operations and a fast walk, so that a press happens within the test
    areas = tuple(dataclasses.replace(a, dwell_s=(0.2, 0.4)) for a in cfg.human.areas)
    cfg = dataclasses.replace(cfg, human=dataclasses.replace(cfg.human, areas=areas,
                                                             walk_speed_mps=4.0))
    human = EmulatedHuman(cfg, emulator.host, seed=1)
    human.tracker.connect()
    human.buttons.connect()
    try:
        presses = []

        def two_presses() -> bool:
            presses.extend(human.buttons.poll())
            return len(presses) >= 2

        wait_until(two_presses, 30, "two operation button presses", poll_s=0.02)
        valid = {a.button for a in cfg.human.areas}
        assert {p.button for p in presses} <= valid
        est = human.tracker.read_latest()
        assert est.status is TrackStatus.OK and est.ok
    finally:
        human.buttons.disconnect()
        human.tracker.disconnect()
    # the walk has stopped (the last user disconnected): the emulator's safety function
    # holds exactly the position the runtime's tracker last reported
    assert human.feed_errors == 0
    emu_pos = emulator.control.status()["human_position_m"]
    assert emu_pos == [float(v) for v in human._pos]  # the last position it walked to


def test_emulated_human_goes_stale_without_the_emulator(emulator_factory, wait_until):
    emu = emulator_factory()
    human = EmulatedHuman(load_scenario("paper-real-calm"), emu.host, seed=0, stale_after_s=0.2)
    human.tracker.connect()
    try:
        assert human.tracker.read_latest().status is TrackStatus.OK
        emu.stop()
        wait_until(lambda: human.tracker.read_latest().status is TrackStatus.STALE, 20,
                   "the tracker to go stale")
        assert human.feed_errors > 0
    finally:
        human.tracker.disconnect()


def test_emulated_human_needs_a_running_emulator(free_host):
    from drivers.base import DeviceError

    human = EmulatedHuman(load_scenario("paper-real-calm"), free_host)
    with pytest.raises(DeviceError, match="hrc-cell emulator --host"):
        human.tracker.connect()
