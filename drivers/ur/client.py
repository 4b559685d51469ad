"""ur_rtde's C++ client as the driver (drivers/ur/driver.py) uses it: each interface in a
process of its own (drivers/ur/remote.py), its errors mapped to the driver's, and the control
interface opened on whichever range of RTDE input registers is free.

A disposed interface is ended with its process, so that ur_rtde's own reconnect (its receive
thread reconnects a control interface that lost its connection, which has segfaulted and hung
the driver's process) never runs behind the driver's back.

Why the register ranges: before that, an interface the driver had disposed of could be inside
ur_rtde's own reconnect when the driver disconnected it; ur_rtde 1.6.5 then waited forever, and
the controller kept that session and the input registers it claimed (0-23), so every new
control interface was refused ("One of the RTDE input registers are already in use"; seen
once in a real-time soak after a 0.6 s stall of the stream: the cell paused for 9 minutes).
With a real controller the same refusal is what a fieldbus adapter or a URCap holding the
lower registers looks like. :func:`open_control_interface` then opens the interface on the
other range (24-47, ur_rtde's ``FLAG_UPPER_RANGE_REGISTERS``; its control script is written for
that range), and the driver keeps the range that worked.
"""

from __future__ import annotations

import logging
import re

from drivers.ur.errors import (
    URConnectionError,
    URError,
    URNotInRemoteControlError,
    URProgramNotRunningError,
    URUnknownVariableError,
)
from drivers.ur.remote import RemoteInterface

log = logging.getLogger("hrc.ur")

def end_interface(obj) -> None:
    """End an interface: its process (drivers/ur/remote.py), every ur_rtde thread in it, and
    its connections."""
    if obj is not None:
        obj.disconnect()


def _import_ur_rtde():
    try:
        import rtde_control
        import rtde_io
        import rtde_receive
    except ImportError as e:  # pragma: no cover - the dependency is pinned
        raise URError("-", f"ur_rtde is not installed ({e}); pip install ur-rtde") from None
    return rtde_receive, rtde_control, rtde_io


_NOT_FOUND_RE = re.compile(r"not found by the controller: \[([^\]]*)\]")


def _map_rtde_error(host: str, e: BaseException, what: str) -> URError:
    text = str(e)
    m = _NOT_FOUND_RE.search(text)
    if m:
        names = [n.strip() for n in m.group(1).split(",") if n.strip()]
        return URUnknownVariableError(host, names)
    low = text.lower()
    if "remote control" in low:
        return URNotInRemoteControlError(
            host, "the teach pendant is in local control; switch it to Remote Control")
    if "failed to start control script" in low or "control script is not running" in low:
        return URProgramNotRunningError(
            host, f"{what}: the controller did not start ur_rtde's control script ({text}); "
                  "is the robot in remote control, powered on, brakes released, no stop "
                  "active, and no other program running on the pendant?")
    if "could not connect" in low or "connection refused" in low or "timeout connecting" in low:
        return URConnectionError(host, f"{what}: {text}")
    if "in use" in low:
        return URConnectionError(host, f"{what}: {text} (another client, a fieldbus adapter "
                                       "or a URCap writes the same RTDE inputs)")
    return URConnectionError(host, f"{what}: {text}")


def registers_in_use(e: BaseException) -> bool:
    """ur_rtde refused the control interface: its input registers are held by someone else."""
    return "in use" in str(e).lower()


def open_control_interface(rtde_control, host: str, frequency_hz: float, *, upper: bool,
                           timeout_s: float = 10.0):
    """A control interface on the ``upper`` (24-47) or lower (0-23) input registers, or on the
    other range when those are in use (module doc). Returns (interface, upper range used).
    Raises what ur_rtde raised when both ranges are refused, or on any other error.

    The interface lives in its own process (:mod:`drivers.ur.remote`); its constructor is
    bounded by ``timeout_s`` (then ``RuntimeError("timeout connecting ...")``)."""
    cls = rtde_control.RTDEControlInterface
    base = cls.FLAG_UPLOAD_SCRIPT
    up = cls.FLAG_UPPER_RANGE_REGISTERS

    def new(flags: int) -> RemoteInterface:
        return RemoteInterface("rtde_control", "RTDEControlInterface",
                               (host, frequency_hz, flags), timeout_s)

    try:
        return new(base | (up if upper else 0)), upper
    except RuntimeError as e:
        if not registers_in_use(e):
            raise
        log.warning("UR %s: RTDE input registers %s in use (%s): trying %s", host,
                    "24-47" if upper else "0-23", e, "0-23" if upper else "24-47")
    return new(base | (0 if upper else up)), not upper


def open_io_interface(host: str, upper: bool, timeout_s: float = 10.0) -> RemoteInterface:
    """ur_rtde's IO interface (the speed slider) in its own process (:mod:`drivers.ur.remote`)."""
    return RemoteInterface("rtde_io", "RTDEIOInterface", (host, False, upper), timeout_s)
