"""The emulator as a program: the `hrc-cell emulator` command, its start-up errors, the walking
operator, and the EmulatedHuman that the `emulator` backend uses."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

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


def test_walking_operator_mode(emulator_factory):
    emu = emulator_factory("--human", "walk", "--seed", "3")
    st = emu.control.status()
    assert st["human_mode"] == "walk"
    p0 = np.array(st["human_position_m"])
    time.sleep(0.3)
    p1 = np.array(emu.control.status()["human_position_m"])
    assert not np.array_equal(p0, p1)  # at least the working jitter moves the centroid


def test_emulated_human_feeds_the_emulator(emulator):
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
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(presses) < 2:
            presses += human.buttons.poll()
            time.sleep(0.02)
        valid = {a.button for a in cfg.human.areas}
        assert len(presses) >= 2 and {p.button for p in presses} <= valid
        est = human.tracker.read_latest()
        assert est.status is TrackStatus.OK and est.ok
        emu_pos = np.array(emulator.control.status()["human_position_m"])
        # the emulator's safety function sees the person the runtime tracks (one step behind)
        assert np.linalg.norm(emu_pos - est.position_m) < 4.0 * 0.05
    finally:
        human.buttons.disconnect()
        human.tracker.disconnect()


def test_emulated_human_goes_stale_without_the_emulator(emulator_factory):
    emu = emulator_factory()
    human = EmulatedHuman(load_scenario("paper-real-calm"), emu.host, seed=0, stale_after_s=0.2)
    human.tracker.connect()
    try:
        assert human.tracker.read_latest().status is TrackStatus.OK
        emu.stop()
        deadline = time.monotonic() + 5
        while human.tracker.read_latest().status is not TrackStatus.STALE:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert human.feed_errors > 0
    finally:
        human.tracker.disconnect()


def test_emulated_human_needs_a_running_emulator(free_host):
    from drivers.base import DeviceError

    human = EmulatedHuman(load_scenario("paper-real-calm"), free_host)
    with pytest.raises(DeviceError, match="hrc-cell emulator --host"):
        human.tracker.connect()
