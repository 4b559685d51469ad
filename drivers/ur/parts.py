"""What the parts of :class:`drivers.ur.driver.URRobot` need of each other, as protocols.

URRobot is put together from its seams (connection.py, readings.py, motion.py, mixins of the
class). Their threads hold a weak reference to the robot and call back into it; what they
call is named here (:class:`ReadingsSink` for the reader thread, :class:`HoldsAsyncStatus` for
the command worker, :class:`CommandQueue` for the motion commands that queue on that worker),
so that no seam imports the class it is part of, nor another seam for a type. The status of
ur_rtde's asynchronous operation (:class:`_AsyncStatus`), which the worker refreshes and the
motion commands read, is here for the same reason.
"""

from __future__ import annotations

import concurrent.futures
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol


@dataclass(frozen=True)
class _AsyncStatus:
    op_id: int
    running: bool
    t_s: float  # when it was read
    changed_t: float  # when (op_id, running) last changed


def _async_update(prev: _AsyncStatus | None, op_id: int, running: bool) -> _AsyncStatus:
    now = time.monotonic()
    if prev is not None and prev.op_id == op_id and prev.running == running:
        return _AsyncStatus(op_id, running, now, prev.changed_t)
    return _AsyncStatus(op_id, running, now, now)


class ReadingsSink(Protocol):
    """What the reader thread (readings.py ``_Reader``) hands each package to."""

    def _publish(self, ts: float, vals: tuple, combined: float, t_obs: float) -> None: ...


class HoldsAsyncStatus(Protocol):
    """What the command worker (connection.py ``_Worker``) refreshes when it is idle."""

    _async: _AsyncStatus | None


class CommandQueue(Protocol):
    """The command worker as the motion commands use it: the one thread that calls
    rtde_control / rtde_io runs what is submitted, in order (``front``: before the rest)."""

    def submit(self, what: str, fn: Callable[[Any, Any], Any],
               front: bool = False) -> concurrent.futures.Future: ...
