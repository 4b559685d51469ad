"""Fixtures shared by every test area.

``wait_until(pred, timeout_s, what)`` polls until ``pred()`` is truthy and returns its value,
or fails the test with ``what`` after ``timeout_s`` (the bound for waiting on threads and
processes: the UR emulator, the cell controller, the web page). ``thread_nices(pid)``: the
nice value of every thread of a process.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest


def _wait_until(pred: Callable[[], object], timeout_s: float = 5.0, what: str = "condition",
                poll_s: float = 0.005):
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not true within {timeout_s} s")
        time.sleep(poll_s)


@pytest.fixture
def wait_until():
    """``wait_until(pred, timeout_s, what)``: poll until ``pred()`` is truthy (bounded)."""
    return _wait_until


def _thread_nice_values(pid: int) -> list[int]:
    out = []
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        fields = stat.read_text().rsplit(")", 1)[1].split()
        out.append(int(fields[16]))  # field 19 of stat: nice
    return out


@pytest.fixture
def thread_nices():
    """``thread_nices(pid)``: the nice value of every thread of process ``pid`` (Linux:
    /proc/PID/task/TID/stat)."""
    return _thread_nice_values
