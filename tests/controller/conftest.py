"""Shared set-up of the controller tests: a session on the simulated cell (virtual time), and
a helper that ticks it until something happens."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

from runtime.config import load_scenario
from runtime.controller.session import open_session
from runtime.controller.settings import ControllerSettings, StationConfig


@pytest.fixture
def cfg():
    return load_scenario("paper-real-calm")


def station(**controller) -> StationConfig:
    return replace(StationConfig(), controller=replace(ControllerSettings(), **controller))


@pytest.fixture
def make_session(tmp_path, cfg):
    """``make_session(**kw)``: a recorded sim session (closed at teardown)."""
    made = []

    def make(*configs, **kw):
        """Positional arguments: a CellConfig and/or a StationConfig, in any order."""
        cfg_ = next((c for c in configs if not isinstance(c, StationConfig)), cfg)
        st = next((c for c in configs if isinstance(c, StationConfig)), station())
        kw.setdefault("web", False)
        kw.setdefault("keyboard", False)
        kw.setdefault("out", tmp_path / f"data{len(made)}")
        s = open_session(cfg_, st, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def step(ctl, n: int = 1) -> None:
    """Advance the simulated world by ``n`` ticks and tick the controller after each."""
    for _ in range(n):
        ctl.clock.sleep_until(ctl.now_s + ctl.tick_s)
        ctl.tick()


def run_until(ctl, pred, max_s: float = 600.0, what: str = "condition") -> None:
    """Tick until ``pred()``; fails (naming ``what``) after ``max_s`` of virtual time."""
    t_end = ctl.now_s + max_s
    while not pred():
        if ctl.now_s > t_end:
            raise AssertionError(f"{what} not reached within {max_s} s of cell time; state "
                                 f"{ctl.state}, reasons {sorted(ctl.pause_reasons)}, "
                                 f"fault {ctl.fault_reason}")
        step(ctl)


def events(ctl, kind: str | None = None) -> list[dict]:
    from runtime.dataset import read_events

    ctl.recorder.drain()  # every event given so far written by the recorder's writer thread
    ev = read_events(ctl.recorder.dir)
    return ev if kind is None else [e for e in ev if e["kind"] == kind]


@pytest.fixture
def h():
    """The helpers above, for the test modules (importlib mode cannot import conftest)."""
    import types

    return types.SimpleNamespace(step=step, run_until=run_until, events=events, station=station)


def _free_address() -> str:
    """A loopback address where nothing listens on RTDE's fixed port 30004."""
    from sim_backends.ur_emulator.process import free_loopback_host

    # 127.x.250.200-249: away from the low addresses tests/ur hands out
    return free_loopback_host(100 + (os.getpid() + 60) % 120, range(62698, 62748))


FAST_CELL = Path(__file__).with_name("fast-cell.toml")


@pytest.fixture
def emulator():
    """The UR controller emulator (separate process) on the fast-cell scenario."""
    from sim_backends.ur_emulator.process import EmulatorProcess

    emu = EmulatorProcess(_free_address(), scenario=str(FAST_CELL),
                          extra_args=["--pstop-unlock-delay-s", "0.3"])
    emu.start()
    yield emu
    emu.stop()
