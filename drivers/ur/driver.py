"""The UR5e (any e-Series arm) over RTDE with ur_rtde: readings, motion, faults, reconnection.

Usage::

    robot = URRobot(URRobotConfig(host="192.168.1.10", tcp_offset=(0, 0, 0.12, 0, 0, 0)))
    robot.connect()                    # clear errors: unreachable, local control, stops...
    st = robot.read_latest()           # never blocks; st.t_s is when it arrived (monotonic)
    robot.move_l(pose, 0.25, 1.2)      # returns at once
    while robot.motion_status().state is MotionState.MOVING: ...
    for ev in robot.poll_events(): ... # connection and safety state changes
    robot.disconnect()

Readings. ``rtde_receive`` with a recipe of only what the runtime needs (``RECIPE``) at the
controller's rate (500 Hz on e-Series), in a process of its own (:mod:`drivers.ur.remote`)
that polls the client and sends each new package (new controller timestamp, read before and
after the fields; a package that changed underneath is read again) with the time it was first
seen; the driver's reader thread keeps each as one consistent :class:`RobotState`. x_r is
the forward kinematics of the measured joints with the nominal DH table and the configured
TCP offset; when an offset is configured it is checked against the controller's TCP pose at
connect (and watched afterwards).

Freshness. ``RobotState.t_s`` is the time (``time.monotonic``) the package was first seen. A
reading older than ``stale_after_s`` is stale: the driver then refuses to start motions,
:meth:`read_fresh` raises, and a ``stale`` event is emitted. ur_rtde's getters silently keep
returning the last values after a disconnect, so this is the only trustworthy signal.

Motion. ``rtde_control`` moveL / moveJ / moveJ_IK, always asynchronous, issued by a worker
thread so that ``move_l`` returns at once. Completion comes from the control script's
asynchronous-operation register plus the measured position reaching the target; progress is
geometric (path fraction). Protective stop, emergency stop, a stopped program or a lost
connection end a motion as FAILED with the cause in its message; ``stop()`` ends it as STOPPED.

Faults and the watchdog. Measured facts about ur_rtde 1.6.5 shape this (see DESIGN.md):
constructors hold the GIL (a hung one freezes every Python thread), ``reconnect()`` can block
forever against a controller that handshakes and sends nothing, and after a dropped
connection ``RTDEControlInterface`` loops on its own reconnect forever, restarting the control
script each time (after a frozen stream two of its threads then race on one socket: a
segfault), while ``disconnect()`` blocks as long as the controller is frozen. So every
interface (receive, control, IO) lives in a process of its own (:mod:`drivers.ur.remote`):
disposing of one ends its process, at once and whatever ur_rtde is doing in it; a constructor
that does not return within ``reconnect_timeout_s`` is ended the same way; ``reconnect()`` is
never called (a new connection is a new process). The watchdog thread: detects loss (closed
connection, no data for ``lost_after_s``, a command not acknowledged within
``command_timeout_s``, an interface's process that died), fails the current motion, ends the
control interface, and then, every ``reconnect_interval_s``, probes the controller with a
bounded pure-Python RTDE handshake (:mod:`drivers.ur.wire`). Only when the controller streams
again (or refuses connections) does it start a new receiver and a new control interface.
Every change is an event: connected,
stale, fresh, disconnected, reconnecting, reconnect_failed, reconnected, control_unavailable,
protective_stop(_cleared), emergency_stop(_cleared), program_stopped, program_running,
robot_mode, tcp_mismatch, closed.
A reconnect whose control interface fails for a connection reason (e.g. IN_USE while the
old interface's connection lingers) is retried; one blocked by the robot's state (a stop,
powered off) completes read-only with ``control_unavailable``, and :meth:`recover` builds the
control interface once the operator has cleared it.

Recovery after a safety stop is explicit (:meth:`recover`): the driver never unlocks a
protective stop or restarts the program on its own.

Speed slider. Off by default (``enable_speed_slider``). It writes the pendant's speed slider
through ``rtde_io``; it is a convenience for commissioning, NOT a safety function: the
controller's safety system (and only it) limits speed near people.

The class is put together from its seams: readings (:mod:`drivers.ur.readings`), connection
and watchdog (:mod:`drivers.ur.connection`), motion and recovery (:mod:`drivers.ur.motion`);
settings in :mod:`drivers.ur.config`.
"""

from __future__ import annotations

import atexit
import collections
import dataclasses
import logging
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass

from drivers.base import Robot, RobotState
from drivers.ur.config import URRobotConfig, named_poses_from_robot_config
from drivers.ur.connection import _Connection, _Worker
from drivers.ur.kinematics import URKinematics
from drivers.ur.motion import _Motion, _MotionCommands
from drivers.ur.parts import _AsyncStatus
from drivers.ur.readings import RECIPE, ConnectionState, _Reader, _Readings

__all__ = [
    "ConnectionState",
    "RECIPE",
    "URRobot",
    "URRobotConfig",
    "URRobotEvent",
    "make_ur_robot_from_config",
    "named_poses_from_robot_config",
]

log = logging.getLogger("hrc.ur")

EVENT_KINDS = ("connected", "stale", "fresh", "disconnected", "reconnecting", "reconnect_failed",
               "reconnected", "protective_stop", "protective_stop_cleared", "emergency_stop",
               "emergency_stop_cleared", "program_stopped", "program_running", "robot_mode",
               "tcp_mismatch", "control_unavailable", "registers_switched", "closed")


@dataclass(frozen=True)
class URRobotEvent:
    t_s: float  # time.monotonic() when it happened
    kind: str  # one of EVENT_KINDS
    message: str = ""


def make_ur_robot_from_config(robot_cfg=None, *, host: str, **overrides) -> URRobot:
    """A :class:`URRobot` for a cell: the model and the named poses come from the cell's robot
    section (duck-typed ``runtime.config.RobotConfig``, may be None), everything else from
    ``overrides`` (fields of :class:`URRobotConfig`)."""
    kwargs = dict(overrides)
    if robot_cfg is not None:
        kwargs.setdefault("model", robot_cfg.model)
        poses = named_poses_from_robot_config(robot_cfg)
        poses.update(kwargs.get("named_poses", {}))
        kwargs["named_poses"] = poses
    return URRobot(URRobotConfig(host=host, **kwargs))


# --------------------------------------------------------------------------- the driver


_LIVE: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_all() -> None:  # pragma: no cover - exercised at interpreter exit
    for robot in list(_LIVE):
        try:
            robot.disconnect()
        except Exception:  # noqa: BLE001
            pass
class URRobot(_Connection, _Readings, _MotionCommands, Robot):
    """A UR e-Series arm through ur_rtde. See the module docstring."""

    name = "ur_robot"

    def __init__(self, config: URRobotConfig | str,
                 on_event: Callable[[URRobotEvent], None] | None = None, **overrides) -> None:
        """``config`` is a :class:`URRobotConfig` or just the controller's host (then
        ``overrides`` are its other fields)."""
        if isinstance(config, str):
            config = URRobotConfig(host=config, **overrides)
        elif overrides:
            config = dataclasses.replace(config, **overrides)
        self.cfg = config
        self.host = config.host
        self.kin = URKinematics(config.model, config.tcp_offset)
        self.on_event = on_event
        self._lock = threading.RLock()
        self._r = self._c = self._io = None
        self._reader: _Reader | None = None
        self._worker: _Worker | None = None
        self._watchdog: threading.Thread | None = None
        self._wd_stop = threading.Event()
        self._latest: RobotState | None = None
        self._last_new_t: float | None = None
        self._first_reading = threading.Event()
        self._readings: collections.deque[RobotState] | None = (
            collections.deque(maxlen=config.keep_readings) if config.keep_readings else None)
        self._packages = 0
        self._state = ConnectionState.DISCONNECTED
        self._control_ready = False
        self._control_reason = "not connected"
        self._events: collections.deque[URRobotEvent] = collections.deque(maxlen=2000)
        self._motion: _Motion | None = None
        self._async: _AsyncStatus | None = None
        self._prev: dict = {}
        self._next_attempt_t = 0.0
        self._attempts = 0
        self._tcp_error_m = float("nan")
        self._tcp_mismatch_reported = False
        self._robot_status_bits = self._safety_status_bits = 0
        self.frequency_hz: float | None = None
        self.controller_version: tuple[int, ...] | None = None
        self.stats = {"packages": 0, "reconnects": 0, "reconnect_failures": 0,
                      "abandoned_calls": 0, "commands": 0, "last_command_roundtrip_s": None,
                      "control_processes_ended": 0, "receiver_processes_ended": 0,
                      "register_range_switches": 0}
        self._upper_registers = False  # the control interface's RTDE input registers: 24-47
        _LIVE.add(self)
    # ------------------------------------------------------------------ properties
    @property
    def _construct_timeout_s(self) -> float:
        """Bound on an interface's constructor (``reconnect_timeout_s``)."""
        return self.cfg.reconnect_timeout_s

    @property
    def is_connected(self) -> bool:
        return self._state in (ConnectionState.CONNECTED, ConnectionState.STALE)

    @property
    def connection_state(self) -> ConnectionState:
        return self._state

    @property
    def control_ready(self) -> bool:
        """True when motions can be commanded (control script up, connection fresh)."""
        return self._control_ready and self._state is ConnectionState.CONNECTED

    @property
    def control_reason(self) -> str:
        return "" if self._control_ready else self._control_reason

    @property
    def packages_received(self) -> int:
        """Distinct RTDE packages seen by the reader since connect()."""
        return self._packages

    def process_ids(self) -> dict[str, int | None]:
        """The interface processes (drivers/ur/remote.py) by name, None where there is none
        now: for the CPU watch (runtime/controller/cpuwatch.py)."""
        return {f"rtde_{name}": (getattr(obj, "pid", None) if obj is not None else None)
                for name, obj in (("receiver", self._r), ("control", self._c),
                                  ("io", self._io))}

    @property
    def status_bits(self) -> dict[str, int]:
        """``robot_status_bits`` and ``safety_status_bits`` of the newest reading (RobotState
        carries what is derived from them: protective_stop, emergency_stop)."""
        return {"robot_status_bits": self._robot_status_bits,
                "safety_status_bits": self._safety_status_bits}

    @property
    def tcp_check_error_m(self) -> float:
        """|FK(q) with tcp_offset - controller TCP position| of the newest reading (NaN
        without a configured offset)."""
        return self._tcp_error_m

    # ------------------------------------------------------------------ events
    def _emit(self, kind: str, message: str = "") -> None:
        ev = URRobotEvent(time.monotonic(), kind, message)
        self._events.append(ev)
        log.info("UR %s: %s %s", self.host, kind, message)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:  # noqa: BLE001 - a consumer bug must not stop the watchdog
                log.exception("on_event callback failed")

    def poll_events(self) -> list[URRobotEvent]:
        """Events since the previous poll, oldest first (never blocks)."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out
