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
"""

from __future__ import annotations

import atexit
import collections
import concurrent.futures
import dataclasses
import enum
import logging
import math
import threading
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from drivers.base import DeviceNotConnectedError, MotionState, MotionStatus, Robot, RobotState
from drivers.ur import wire
from drivers.ur.client import (
    _import_ur_rtde,
    _map_rtde_error,
    end_interface,
    open_control_interface,
    open_io_interface,
)
from drivers.ur.errors import (
    URCommandError,
    URConfigError,
    URConnectionError,
    UREmergencyStopError,
    URError,
    URNotInRemoteControlError,
    URProgramNotRunningError,
    URProtectiveStopError,
    URRobotNotReadyError,
    URStaleDataError,
)
from drivers.ur.kinematics import DH_PARAMETERS, URKinematics, matrix_to_pose
from drivers.ur.remote import RemoteReceiver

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

# The RTDE output recipe: only what RobotState needs.
RECIPE: tuple[str, ...] = (
    "timestamp", "actual_q", "actual_TCP_pose", "speed_scaling", "target_speed_fraction",
    "robot_mode", "safety_mode", "robot_status_bits", "safety_status_bits", "runtime_state",
    "actual_digital_input_bits",
)

ROBOT_MODE_RUNNING = 7
RUNTIME_PLAYING = 2
SAFETY_BIT_PROTECTIVE = 2  # safety_status_bits, as ur_rtde's isProtectiveStopped
SAFETY_BIT_EMERGENCY = 7  # as ur_rtde's isEmergencyStopped
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
               3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING",
               8: "UPDATING_FIRMWARE"}

# ur_rtde's argument limits (it raises range_error outside them)
TOOL_SPEED_MAX, TOOL_ACCEL_MAX = 3.0, 150.0
JOINT_SPEED_MAX, JOINT_ACCEL_MAX = 3.14, 40.0

EVENT_KINDS = ("connected", "stale", "fresh", "disconnected", "reconnecting", "reconnect_failed",
               "reconnected", "protective_stop", "protective_stop_cleared", "emergency_stop",
               "emergency_stop_cleared", "program_stopped", "program_running", "robot_mode",
               "tcp_mismatch", "control_unavailable", "registers_switched", "closed")


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class URRobotConfig:
    """Settings of one UR arm. ``source`` names where they came from (for error messages)."""

    host: str
    model: str = "UR5e"
    frequency_hz: float | None = None  # None: the controller's rate (500 e-Series, 125 CB3)
    stale_after_s: float = 0.25  # a reading older than this is stale
    lost_after_s: float = 1.0  # no new reading for this long: the connection is lost
    tcp_offset: tuple[float, ...] | None = None  # TCP in the flange frame, as on the pendant
    tcp_check_tolerance_m: float = 0.005
    enable_speed_slider: bool = False  # NOT a safety function; see the module docstring
    speed_slider_fraction: float | None = None  # written at connect when enabled
    read_only: bool = False  # readings only: no control script, no motion
    connect_timeout_s: float = 5.0
    reconnect: bool = True
    reconnect_interval_s: float = 0.5
    # building one ur_rtde interface (its constructor, in a process of its own: connect, and
    # for the control interface the script's upload and start) longer than this is abandoned,
    # its process ended; on connect and on every reconnect
    reconnect_timeout_s: float = 10.0
    probe_timeout_s: float = 1.0
    command_timeout_s: float = 3.0  # a command the controller does not acknowledge in time
    program_start_timeout_s: float = 5.0
    stop_deceleration: float = 2.0  # stopL [m/s^2] / stopJ [rad/s^2]
    position_tolerance_m: float = 0.001  # "reached" for moveL
    joint_tolerance_rad: float = 0.002  # "reached" for moveJ
    default_speed_mps: float = 0.25
    default_accel_mps2: float = 1.2
    default_joint_speed_radps: float = 1.05
    default_joint_accel_radps2: float = 1.4
    poll_interval_s: float = 0.0004  # the receiver process polls ur_rtde this often (well
    # below 2 ms; half a package period after each package)
    # the receiver process's nice value, ur_rtde's receive thread in it included (0: the
    # driver's; -20..19, lower runs first): on a loaded cell PC a receiver descheduled for
    # more than 2 ms misses packages. Below 0 needs
    # CAP_SYS_NICE (root, or systemd's Nice= / AmbientCapabilities); refused, the driver
    # says so (a "warning" event) and reads at the process's priority. A scheduling
    # priority, not a safety function: the controller's own safety never depends on it.
    reader_nice: int = 0
    keep_readings: int = 0  # keep the last N readings for recent_readings() (0: off)
    named_poses: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    source: str = "URRobotConfig"

    def __post_init__(self) -> None:
        def fail(name: str, msg: str) -> URConfigError:
            return URConfigError(self.source, name, msg)

        if not isinstance(self.host, str) or not self.host.strip():
            raise fail("host", f"expected a host name or IP address, got {self.host!r}")
        if self.model not in DH_PARAMETERS:
            raise fail("model", f"expected one of {', '.join(DH_PARAMETERS)}, got "
                                f"{self.model!r}")
        for name in ("stale_after_s", "lost_after_s", "connect_timeout_s",
                     "reconnect_interval_s", "reconnect_timeout_s", "probe_timeout_s",
                     "command_timeout_s", "program_start_timeout_s",
                     "stop_deceleration",
                     "position_tolerance_m", "joint_tolerance_rad", "tcp_check_tolerance_m",
                     "poll_interval_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v <= 0:
                raise fail(name, f"expected a positive number, got {v!r}")
        if isinstance(self.reader_nice, bool) or not isinstance(self.reader_nice, int) \
                or not -20 <= self.reader_nice <= 19:
            raise fail("reader_nice", f"expected an integer in -20..19, got {self.reader_nice!r}")
        if isinstance(self.keep_readings, bool) or not isinstance(self.keep_readings, int) \
                or self.keep_readings < 0:
            raise fail("keep_readings", f"expected an integer >= 0, got {self.keep_readings!r}")
        if self.lost_after_s < self.stale_after_s:
            raise fail("lost_after_s", f"must be >= stale_after_s ({self.stale_after_s})")
        if self.frequency_hz is not None and not (0 < self.frequency_hz <= 500):
            raise fail("frequency_hz", f"expected (0, 500] or None, got {self.frequency_hz!r}")
        if self.tcp_offset is not None:
            off = tuple(self.tcp_offset)
            if len(off) != 6 or not all(isinstance(v, int | float) and math.isfinite(v)
                                        for v in off):
                raise fail("tcp_offset", f"expected 6 numbers [x, y, z, rx, ry, rz], got "
                                         f"{self.tcp_offset!r}")
            object.__setattr__(self, "tcp_offset", tuple(float(v) for v in off))
        if self.speed_slider_fraction is not None:
            if not self.enable_speed_slider:
                raise fail("speed_slider_fraction", "set, but enable_speed_slider is false")
            if not 0.0 <= float(self.speed_slider_fraction) <= 1.0:
                raise fail("speed_slider_fraction", f"expected [0, 1], got "
                                                    f"{self.speed_slider_fraction!r}")
        for name, (lo, hi) in {"default_speed_mps": (0, TOOL_SPEED_MAX),
                               "default_accel_mps2": (0, TOOL_ACCEL_MAX),
                               "default_joint_speed_radps": (0, JOINT_SPEED_MAX),
                               "default_joint_accel_radps2": (0, JOINT_ACCEL_MAX)}.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and lo < v <= hi):
                raise fail(name, f"expected a number in ({lo}, {hi}], got {v!r}")
        poses = {}
        for k, v in dict(self.named_poses).items():
            p = tuple(v)
            if len(p) != 6 or not all(isinstance(x, int | float) and math.isfinite(x) for x in p):
                raise fail(f"named_poses[{k!r}]", f"expected 6 numbers, got {v!r}")
            poses[str(k)] = tuple(float(x) for x in p)
        object.__setattr__(self, "named_poses", poses)

    @classmethod
    def from_mapping(cls, table: Mapping, source: str = "config",
                     prefix: str = "") -> URRobotConfig:
        """Build from a parsed TOML table; unknown keys and bad values name ``source`` and the
        dotted key (``prefix`` + field)."""
        names = {f.name for f in dataclasses.fields(cls)} - {"source"}
        for k in table:
            if k not in names:
                raise URConfigError(source, f"{prefix}{k}",
                                    f"unknown key (allowed: {', '.join(sorted(names))})")
        kwargs = dict(table)
        if "tcp_offset" in kwargs and kwargs["tcp_offset"] is not None:
            kwargs["tcp_offset"] = tuple(kwargs["tcp_offset"])
        try:
            return cls(source=source, **kwargs)
        except URConfigError as e:
            raise URConfigError(source, f"{prefix}{e.field}",
                                str(e).split(": ", 2)[-1]) from None
        except TypeError as e:
            raise URConfigError(source, prefix.rstrip(".") or "(table)", str(e)) from None


def named_poses_from_robot_config(robot_cfg) -> dict[str, tuple[float, ...]]:
    """Named TCP poses of a cell from its robot section (duck-typed
    ``runtime.config.RobotConfig``): ``home``, ``pick``, ``pick:above``, and for each box
    ``<name>`` and ``<name>:above``, all with the configured tool orientation."""
    orient = tuple(float(v) for v in robot_cfg.tool_orientation_rad)
    h = float(robot_cfg.approach_height_m)

    def pose(xyz, above=False):
        x, y, z = (float(v) for v in xyz)
        return (x, y, z + (h if above else 0.0)) + orient

    out = {"home": pose(robot_cfg.home_position_m),
           "pick": pose(robot_cfg.pick_position_m),
           "pick:above": pose(robot_cfg.pick_position_m, True)}
    for b in robot_cfg.boxes:
        out[b.name] = pose(b.position_m)
        out[f"{b.name}:above"] = pose(b.position_m, True)
    return out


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


# --------------------------------------------------------------------------- helpers


class ConnectionState(enum.Enum):
    DISCONNECTED = "disconnected"  # not connected (never, or closed by disconnect())
    CONNECTED = "connected"  # readings arrive and are fresh
    STALE = "stale"  # connected, but the newest reading is older than stale_after_s
    LOST = "lost"  # connection lost; the watchdog is reconnecting


@dataclass(frozen=True)
class URRobotEvent:
    t_s: float  # time.monotonic() when it happened
    kind: str  # one of EVENT_KINDS
    message: str = ""


@dataclass
class _Motion:
    kind: str  # "l" (moveL), "j" (moveJ), "jik" (moveJ to a pose, controller's IK)
    target: tuple[float, ...]
    start: np.ndarray
    speed: float
    accel: float
    issued_t: float
    state: MotionState = MotionState.MOVING
    message: str = ""
    acked_t: float | None = None
    op_before: int | None = None
    op_seen_running: bool = False
    stop_requested: bool = False
    progress: float = 0.0
    roundtrip_s: float | None = None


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


# --------------------------------------------------------------------------- threads


class _Reader(threading.Thread):
    """Publishes each package the receiver process (drivers/ur/remote.py) sends as one
    RobotState; waits on its pipe (the 500 Hz polling is in that process)."""

    def __init__(self, robot: URRobot, r: RemoteReceiver) -> None:
        super().__init__(name="ur-reader", daemon=True)
        self.robot_ref = weakref.ref(robot)
        self.r = r
        self.stop_flag = threading.Event()
        self.connected = bool(r.info.get("connected", True))

    def run(self) -> None:
        r = self.r
        while not self.stop_flag.is_set():
            try:
                msg = r.next_message(0.1)
            except EOFError:  # the process ended: no more data (the watchdog sees it)
                self.connected = False
                return
            if msg is None:
                continue
            robot = self.robot_ref()
            if robot is None:
                return
            if msg[0] == "pkgs":
                for ts, vals, combined, t_obs in msg[1]:
                    robot._publish(ts, vals, combined, t_obs)
            elif msg[0] == "conn":
                self.connected = bool(msg[1])
            del robot


class _Worker(threading.Thread):
    """The only thread that calls rtde_control / rtde_io: runs queued commands, and when idle
    refreshes the asynchronous-operation status and the connection flag."""

    def __init__(self, robot: URRobot, c, io) -> None:
        super().__init__(name="ur-worker", daemon=True)
        self.robot_ref = weakref.ref(robot)
        self.c, self.io = c, io
        self.queue: collections.deque = collections.deque()
        self.cond = threading.Condition()
        self.stop_flag = threading.Event()
        self.busy_since: float | None = None
        self.busy_what = ""
        self.c_connected = True
        self.c_disconnected_since: float | None = None

    def submit(self, what: str, fn: Callable, front: bool = False) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()
        with self.cond:
            item = (what, fn, fut)
            if front:
                self.queue.appendleft(item)
            else:
                self.queue.append(item)
            self.cond.notify()
        return fut

    def run(self) -> None:
        while not self.stop_flag.is_set():
            with self.cond:
                if not self.queue:
                    self.cond.wait(0.01)  # a command wakes it at once
                item = self.queue.popleft() if self.queue else None
            robot = self.robot_ref()
            if robot is None:
                return
            if item is not None:
                what, fn, fut = item
                if not fut.set_running_or_notify_cancel():
                    continue
                self.busy_since, self.busy_what = time.monotonic(), what
                try:
                    fut.set_result(fn(self.c, self.io))
                except BaseException as e:  # noqa: BLE001 - handed to the caller
                    fut.set_exception(e)
                finally:
                    self.busy_since = None
            if self.c is not None and not self.stop_flag.is_set():
                try:
                    st, conn = self.c.status()  # one round trip to its process
                    robot._async = _async_update(robot._async, int(st.operationId()),
                                                 bool(st.isAsyncOperationRunning()))
                except Exception:  # noqa: BLE001
                    conn = False
                now = time.monotonic()
                if conn:
                    self.c_disconnected_since = None
                elif self.c_disconnected_since is None:
                    self.c_disconnected_since = now
                self.c_connected = conn
            del robot

    def cancel_pending(self) -> None:
        with self.cond:
            while self.queue:
                _, _, fut = self.queue.popleft()
                fut.cancel()


# --------------------------------------------------------------------------- the driver


_LIVE: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_all() -> None:  # pragma: no cover - exercised at interpreter exit
    for robot in list(_LIVE):
        try:
            robot.disconnect()
        except Exception:  # noqa: BLE001
            pass


class URRobot(Robot):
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
        return {f"rtde {name}": (getattr(obj, "pid", None) if obj is not None else None)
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

    # ------------------------------------------------------------------ readings
    def _publish(self, ts: float, vals: tuple, combined: float, t_obs: float) -> None:
        q, pose, s, slider, mode, smode, rbits, sbits, runtime, di = vals
        q_a = np.array(q, dtype=float)
        pose_a = np.array(pose, dtype=float)
        if q_a.shape == (6,) and np.all(np.isfinite(q_a)):
            rows = self.kin._fk_rows(q_a)
            t = self.kin._tcp_rows  # identity without a configured offset: the flange
            x_r = np.array([rows[4 * i] * t[3] + rows[4 * i + 1] * t[7]
                            + rows[4 * i + 2] * t[11] + rows[4 * i + 3] for i in range(3)])
            if self.cfg.tcp_offset is not None:
                self._tcp_error_m = float(np.linalg.norm(x_r - pose_a[:3]))
        else:
            x_r = np.full(3, np.nan)
        state = RobotState(
            t_s=t_obs, q_rad=q_a, tcp_pose=pose_a, x_r_m=x_r, speed_scaling=float(s),
            speed_slider=float(slider), speed_scaling_combined=float(combined),
            protective_stop=bool(int(sbits) >> SAFETY_BIT_PROTECTIVE & 1),
            emergency_stop=bool(int(sbits) >> SAFETY_BIT_EMERGENCY & 1),
            program_running=int(runtime) == RUNTIME_PLAYING, robot_mode=int(mode),
            safety_mode=int(smode), runtime_state=int(runtime), digital_inputs=int(di),
            controller_time_s=float(ts), connected=True)
        self._latest = state
        if self._readings is not None:
            self._readings.append(state)
        self._last_new_t = t_obs
        self._packages += 1
        self.stats["packages"] = self._packages
        self._robot_status_bits = int(rbits)
        self._safety_status_bits = int(sbits)
        self._first_reading.set()

    def read_latest(self) -> RobotState:
        """The newest reading (never blocks). ``connected`` is False while the connection is
        lost; compare ``t_s`` with ``time.monotonic()`` for its age."""
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: no reading yet; call "
                                          "connect() first")
        if self._state in (ConnectionState.LOST, ConnectionState.DISCONNECTED):
            return dataclasses.replace(st, connected=False)
        return st

    def recent_readings(self) -> list[RobotState]:
        """Every reading kept (one per distinct RTDE package, oldest first); needs
        ``keep_readings`` > 0."""
        if self._readings is None:
            raise URConfigError(self.cfg.source, "keep_readings", "is 0: no readings are kept")
        return list(self._readings)

    def read_fresh(self, max_age_s: float | None = None) -> RobotState:
        """The newest reading, or URStaleDataError if it is older than ``max_age_s``
        (default ``stale_after_s``) or the connection is lost."""
        st = self.read_latest()
        limit = self.cfg.stale_after_s if max_age_s is None else max_age_s
        age = time.monotonic() - st.t_s
        if not st.connected or age > limit:
            raise URStaleDataError(self.host, f"newest reading is {age * 1e3:.0f} ms old "
                                              f"(limit {limit * 1e3:.0f} ms; connection "
                                              f"{self._state.value})")
        return st

    def flange_pose(self, state: RobotState | None = None) -> np.ndarray:
        """Flange pose [x, y, z, rx, ry, rz] from FK of the measured joints (nominal DH)."""
        st = state or self.read_latest()
        return matrix_to_pose(self.kin.fk_flange(st.q_rad))

    # ------------------------------------------------------------------ connect
    def connect(self) -> None:
        """Connect and check the controller. Raises URConnectionError (unreachable, silent),
        URNotInRemoteControlError, URProtectiveStopError, UREmergencyStopError,
        URRobotNotReadyError, URProgramNotRunningError, URUnknownVariableError or
        URConfigError (TCP offset disagrees with the controller)."""
        if self._state is not ConnectionState.DISCONNECTED:
            return
        try:
            self._connect()
        except BaseException:
            self._teardown()
            raise
        self._state = ConnectionState.CONNECTED
        self._reset_transitions()
        self._wd_stop.clear()
        self._watchdog = threading.Thread(target=self._watch_loop, name="ur-watchdog",
                                          daemon=True)
        self._watchdog.start()
        self._emit("connected", f"{self.frequency_hz:g} Hz, PolyScope "
                                f"{'.'.join(map(str, self.controller_version or ()))}"
                                + ("" if self._control_ready else
                                   f"; no control: {self._control_reason}"))

    def _connect(self) -> None:
        cfg, host = self.cfg, self.host
        _import_ur_rtde()
        probe = wire.probe_rtde(host, cfg.connect_timeout_s)
        if probe.result is wire.ProbeResult.UNREACHABLE:
            raise URConnectionError(host, f"cannot reach the controller: {probe.detail} (is it "
                                          "powered on, and is the address right?)")
        if not probe.ok:
            raise URConnectionError(host, f"the controller does not stream RTDE data: "
                                          f"{probe.detail}")
        self.controller_version = probe.version
        try:
            report = wire.read_controller_report(host, cfg.connect_timeout_s)
        except wire.DashboardError as e:
            raise URConnectionError(host, f"dashboard server unreachable: {e}") from None
        self.controller_version = report.polyscope_version or probe.version
        if not cfg.read_only:
            self._check_report(report)
        r = self._new_receiver()
        self._r = r
        major = (probe.version or (5,))[0]
        self.frequency_hz = cfg.frequency_hz or (500.0 if major > 3 else 125.0)
        self._first_reading.clear()
        self._start_reader(r)
        if not self._first_reading.wait(cfg.connect_timeout_s):
            raise URConnectionError(host, f"no RTDE data within {cfg.connect_timeout_s:g} s "
                                          "of connecting")
        self._check_tcp_offset()
        self._reset_transitions()
        if not cfg.read_only:
            err = self._open_control()
            if err is not None:
                raise err
        elif cfg.enable_speed_slider:
            self._open_io_only()

    def _check_report(self, report: wire.ControllerReport) -> None:
        host = self.host
        if report.remote_control is False:
            raise URNotInRemoteControlError(
                host, "the teach pendant is in local control: switch it to Remote Control "
                      "(PolyScope header, or Settings > System > Remote Control)")
        if "EMERGENCY" in report.safety_status:
            raise UREmergencyStopError(
                host, f"emergency stop ({report.safety_status}): release the emergency stop "
                      "button, then power on and release the brakes on the teach pendant")
        if report.safety_status == "PROTECTIVE_STOP":
            raise URProtectiveStopError(
                host, "protective stop: find and remove its cause, then unlock it on the teach "
                      "pendant (or URRobot.recover(unlock_protective_stop=True) once connected "
                      "read-only)")
        if report.safety_status not in ("NORMAL", "REDUCED"):
            raise URProtectiveStopError(host, f"safety status {report.safety_status}: clear it "
                                              "on the teach pendant")
        if report.robot_mode != "RUNNING":
            raise URRobotNotReadyError(
                host, f"robot mode {report.robot_mode}: power the arm on and release the "
                      "brakes on the teach pendant")

    def _check_tcp_offset(self) -> None:
        if self.cfg.tcp_offset is None:
            return
        err = self._tcp_error_m
        if not math.isfinite(err) or err > self.cfg.tcp_check_tolerance_m:
            st = self._latest
            raise URConfigError(
                self.cfg.source, "tcp_offset",
                f"{list(self.cfg.tcp_offset)} puts the TCP {err * 1e3:.1f} mm away from the "
                f"controller's TCP pose {np.round(st.tcp_pose[:3], 4).tolist() if st else '?'} "
                f"(tolerance {self.cfg.tcp_check_tolerance_m * 1e3:.1f} mm): set it to the TCP "
                "configured on the teach pendant (Installation > General > TCP)")

    def _new_receiver(self) -> RemoteReceiver:
        """A receive interface in its own process (drivers/ur/remote.py), at ``reader_nice``."""
        cfg = self.cfg
        try:
            r = RemoteReceiver(self.host, cfg.frequency_hz or -1.0, list(RECIPE),
                               poll_s=cfg.poll_interval_s, nice=cfg.reader_nice,
                               timeout_s=self._construct_timeout_s)
        except RuntimeError as e:
            raise _map_rtde_error(self.host, e, "RTDE receive interface") from None
        if r.info.get("nice_error"):
            self._emit("warning", f"reader_nice {cfg.reader_nice} refused "
                                  f"({r.info['nice_error']}): reading at the process's "
                                  "priority (needs CAP_SYS_NICE below 0)")
        return r

    def _start_reader(self, r: RemoteReceiver) -> None:
        self._reader = _Reader(self, r)
        self._reader.start()

    def _stop_reader(self) -> None:
        """Stop the reader thread and end the receiver's process."""
        rd, self._reader = self._reader, None
        r, self._r = self._r, None
        if rd is not None:
            rd.stop_flag.set()
        if r is not None:
            end_interface(r)
            self.stats["receiver_processes_ended"] += 1
        if rd is not None:
            rd.join(0.5)
            if rd.is_alive():  # descheduled on a loaded machine; it ends on its own
                self.stats["abandoned_calls"] += 1

    def _open_control(self) -> URError | None:
        """Create the control (and IO) interfaces; returns the error instead of raising."""
        _, rtde_control, _ = _import_ur_rtde()
        cfg, host = self.cfg, self.host
        st = self._latest
        reason = self._control_blocker(st, for_start=True)
        if reason is not None:
            self._control_ready, self._control_reason = False, reason[1]
            return reason[0]
        freq = cfg.frequency_hz or -1.0
        try:
            # on the register range that worked last, or the other one when it is held by
            # someone else (a fieldbus adapter, a URCap; drivers/ur/client.py)
            c, upper = open_control_interface(rtde_control, host, freq,
                                              upper=self._upper_registers,
                                              timeout_s=self._construct_timeout_s)
        except RuntimeError as e:
            err = _map_rtde_error(host, e, "RTDE control interface")
            self._control_ready, self._control_reason = False, str(err)
            return err
        io = None
        if cfg.enable_speed_slider:
            try:
                io = open_io_interface(host, upper, self._construct_timeout_s)
            except RuntimeError as e:
                end_interface(c)
                err = _map_rtde_error(host, e, "RTDE IO interface")
                self._control_ready, self._control_reason = False, str(err)
                return err
        if upper != self._upper_registers:
            self.stats["register_range_switches"] += 1
            self._emit("registers_switched", f"RTDE input registers {'24-47' if upper else '0-23'}"
                       f": the others are held by another client")
            self._upper_registers = upper
        self._c, self._io = c, io
        self._worker = _Worker(self, c, io)
        self._worker.start()
        if not self._wait(lambda s: s.program_running, cfg.program_start_timeout_s):
            self._control_ready = False
            self._control_reason = "control script not running"
            return URProgramNotRunningError(
                host, f"the control script did not start within {cfg.program_start_timeout_s:g}"
                      " s of uploading it")
        if io is not None and cfg.speed_slider_fraction is not None:
            fut = self._worker.submit("setSpeedSlider",
                                      lambda c, io: io.setSpeedSlider(cfg.speed_slider_fraction))
            fut.result(cfg.command_timeout_s)
        self._control_ready, self._control_reason = True, ""
        return None

    def _open_io_only(self) -> None:
        _import_ur_rtde()
        try:
            io = open_io_interface(self.host, self._upper_registers, self._construct_timeout_s)
        except RuntimeError as e:
            raise _map_rtde_error(self.host, e, "RTDE IO interface") from None
        self._io = io
        self._worker = _Worker(self, None, io)
        self._worker.start()

    def _control_blocker(self, st: RobotState | None, for_start: bool = False
                         ) -> tuple[URError, str] | None:
        """Why motions cannot run now (an error and a short reason), or None."""
        host = self.host
        if st is None:
            return URConnectionError(host, "no reading yet"), "no reading"
        if st.emergency_stop:
            return (UREmergencyStopError(host, "emergency stop active: release it, then power "
                                               "on and release the brakes on the pendant"),
                    "emergency stop")
        if st.protective_stop:
            return (URProtectiveStopError(host, "protective stop: remove its cause and unlock it "
                                                "(pendant or recover(unlock_protective_stop="
                                                "True))"), "protective stop")
        if st.robot_mode != ROBOT_MODE_RUNNING:
            name = ROBOT_MODES.get(st.robot_mode, str(st.robot_mode))
            return (URRobotNotReadyError(host, f"robot mode {name}: power on and release the "
                                               "brakes on the teach pendant"),
                    f"robot mode {name}")
        if not for_start and not st.program_running:
            return (URProgramNotRunningError(host, "the control script is not running (stopped "
                                                   "on the pendant or by a fault): call "
                                                   "recover()"), "program not running")
        return None

    def _wait(self, pred: Callable[[RobotState], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self._latest
            if st is not None and self._last_new_t is not None and \
                    self._last_new_t > time.monotonic() - self.cfg.stale_after_s and pred(st):
                return True
            time.sleep(0.005)
        return False

    # ------------------------------------------------------------------ disconnect
    def disconnect(self) -> None:
        """Stop the threads and close every interface (bounded; never hangs)."""
        was = self._state
        self._wd_stop.set()
        wd = self._watchdog
        if wd is not None and wd is not threading.current_thread():
            cfg = self.cfg  # an attempt's bounded steps: the probe, two interfaces, two waits
            wd.join(2 * cfg.reconnect_timeout_s + cfg.probe_timeout_s + cfg.connect_timeout_s
                    + cfg.program_start_timeout_s + 2.0)
        self._watchdog = None
        self._teardown()
        self._state = ConnectionState.DISCONNECTED
        if was is not ConnectionState.DISCONNECTED:
            self._emit("closed", "disconnected by the caller")

    def _teardown(self) -> None:
        self._fail_motion("driver disconnected")
        self._stop_reader()
        self._dispose_control()
        self._control_ready, self._control_reason = False, "not connected"

    def _dispose_control(self) -> None:
        """End the control and IO interfaces: each lives in its own process
        (drivers/ur/remote.py), ended with every thread of ur_rtde's in it, also while the
        worker is inside one of its calls (that call then fails) and while ur_rtde is inside
        its own reconnect (which, in the driver's process, raced into a segfault)."""
        w, self._worker = self._worker, None
        if w is not None:
            w.stop_flag.set()
            w.cancel_pending()
            with w.cond:
                w.cond.notify()
        for o in (self._c, self._io):
            if o is not None:
                end_interface(o)
                self.stats["control_processes_ended"] += 1
        self._c = self._io = None
        if w is not None:
            w.join(0.5)
            if w.is_alive():
                self.stats["abandoned_calls"] += 1
        self._async = None
        self._control_ready = False

    # ------------------------------------------------------------------ the watchdog
    def _watch_loop(self) -> None:
        while not self._wd_stop.wait(0.01):
            try:
                self._watch_once()
            except Exception:  # noqa: BLE001 - the watchdog must survive anything
                log.exception("UR watchdog")
        if self._state is ConnectionState.DISCONNECTED:
            self._teardown()  # disconnect() stopped waiting for it: end what it built since

    def _watch_once(self) -> None:
        cfg = self.cfg
        now = time.monotonic()
        st = self._latest
        age = now - self._last_new_t if self._last_new_t is not None else math.inf
        if self._state in (ConnectionState.CONNECTED, ConnectionState.STALE):
            reason = None
            rd, w = self._reader, self._worker
            if rd is not None and not rd.r.alive:
                reason = f"the RTDE receiver process ended ({rd.r.exit_text()})"
            elif rd is None or not rd.connected:
                reason = "the controller closed the RTDE connection"
            elif age > cfg.lost_after_s:
                reason = f"no RTDE data for {age:.1f} s"
            elif w is not None and w.busy_since is not None and \
                    now - w.busy_since > cfg.command_timeout_s:
                reason = (f"the controller did not acknowledge {w.busy_what} within "
                          f"{cfg.command_timeout_s:g} s")
            elif w is not None and w.c is not None and w.c_disconnected_since is not None and \
                    now - w.c_disconnected_since > 0.1:
                reason = "the control interface lost its connection"
                alive = getattr(w.c, "alive", True)
                if not alive:
                    reason = f"the control interface's process ended ({w.c.exit_text()})"
            if reason is not None:
                self._set_lost(reason)
            elif age > cfg.stale_after_s and self._state is ConnectionState.CONNECTED:
                self._state = ConnectionState.STALE
                self._emit("stale", f"newest reading is {age * 1e3:.0f} ms old")
            elif age <= cfg.stale_after_s and self._state is ConnectionState.STALE:
                self._state = ConnectionState.CONNECTED
                self._emit("fresh", "")
        if st is not None and age <= cfg.stale_after_s:
            self._transitions(st)
        if self._state is ConnectionState.LOST and cfg.reconnect and now >= self._next_attempt_t:
            self._attempt_reconnect()
            self._next_attempt_t = time.monotonic() + cfg.reconnect_interval_s

    def _set_lost(self, reason: str) -> None:
        self._state = ConnectionState.LOST
        self._control_ready, self._control_reason = False, f"connection lost: {reason}"
        self._fail_motion(f"connection lost: {reason}")
        self._dispose_control()  # ends ur_rtde's own reconnect with the interface's process
        self._attempts = 0
        self._next_attempt_t = time.monotonic()
        self._emit("disconnected", reason)

    def _attempt_reconnect(self) -> None:
        cfg, host = self.cfg, self.host
        self._attempts += 1
        self._emit("reconnecting", f"attempt {self._attempts}")
        probe = wire.probe_rtde(host, cfg.probe_timeout_s)
        if not probe.ok:
            self._reconnect_failed(probe.detail)
            return
        self._dispose_control()
        t_attempt = time.monotonic()
        try:
            self._restore_receive()
        except URError as e:
            self._reconnect_failed(str(e))
            return
        if not self._wait(lambda s: s.t_s >= t_attempt, cfg.connect_timeout_s):
            self._reconnect_failed("reconnected, but no RTDE data arrived within "
                                   f"{cfg.connect_timeout_s:g} s")
            return
        self._reset_transitions()
        msg = ""
        if not cfg.read_only:
            err = self._open_control()
            if isinstance(err, URConnectionError):
                # transient (e.g. IN_USE: the old interface's connection is not gone yet)
                self._dispose_control()
                self._reconnect_failed(f"control interface: {err}")
                return
            if err is not None:
                # the robot's state blocks motion (a stop, powered off...): the operator acts,
                # then recover() builds the control interface
                msg = f"; no control: {err}"
                self._emit("control_unavailable", str(err))
        self._state = ConnectionState.CONNECTED
        self.stats["reconnects"] += 1
        self._emit("reconnected", f"after {self._attempts} attempt(s){msg}")

    def _reconnect_failed(self, detail: str) -> None:
        self.stats["reconnect_failures"] += 1
        self._emit("reconnect_failed", detail)

    def _restore_receive(self) -> None:
        """A new receiver process, unless the stream came back by itself. Never reconnects an
        interface: ur_rtde's reconnect() can block forever against a controller that
        handshakes and sends nothing; a constructor that does not return is bounded."""
        r, rd = self._r, self._reader
        fresh = self._last_new_t is not None and \
            time.monotonic() - self._last_new_t <= self.cfg.stale_after_s
        if r is not None and rd is not None and rd.connected and fresh:
            return  # the stream came back by itself
        self._stop_reader()
        r = self._new_receiver()
        if not r.info.get("connected", True):
            end_interface(r)  # the constructor gave up waiting for data (after ~2.5 s)
            self.stats["receiver_processes_ended"] += 1
            raise URConnectionError(self.host, "a new RTDE receive interface connected but got "
                                               "no data")
        self._r = r
        self._start_reader(r)

    @staticmethod
    def _observed(st: RobotState) -> dict:
        return {"protective_stop": st.protective_stop, "emergency_stop": st.emergency_stop,
                "program_running": st.program_running, "robot_mode": st.robot_mode}

    def _reset_transitions(self) -> None:
        """Changes are reported relative to the newest reading from now on."""
        st = self._latest
        self._prev = self._observed(st) if st is not None else {}

    def _transitions(self, st: RobotState) -> None:
        prev = self._prev
        cur = self._observed(st)
        if not prev:
            self._prev = cur
            return
        if cur["protective_stop"] != prev["protective_stop"]:
            self._emit("protective_stop" if cur["protective_stop"] else
                       "protective_stop_cleared")
        if cur["emergency_stop"] != prev["emergency_stop"]:
            self._emit("emergency_stop" if cur["emergency_stop"] else "emergency_stop_cleared")
        if cur["program_running"] != prev["program_running"]:
            self._emit("program_running" if cur["program_running"] else "program_stopped",
                       f"runtime state {st.runtime_state}")
        if cur["robot_mode"] != prev["robot_mode"]:
            self._emit("robot_mode", ROBOT_MODES.get(st.robot_mode, str(st.robot_mode)))
        if self.cfg.tcp_offset is not None:
            bad = self._tcp_error_m > self.cfg.tcp_check_tolerance_m
            if bad and not self._tcp_mismatch_reported:
                self._emit("tcp_mismatch", f"FK with tcp_offset is {self._tcp_error_m * 1e3:.1f}"
                                           " mm from the controller's TCP (TCP changed on the "
                                           "pendant?)")
            self._tcp_mismatch_reported = bad
        self._prev = cur

    # ------------------------------------------------------------------ motion
    def _fail_motion(self, message: str) -> None:
        with self._lock:
            m = self._motion
            if m is not None and m.state is MotionState.MOVING:
                m.state, m.message = MotionState.FAILED, message

    def _motion_blocker(self) -> str | None:
        if self._state is ConnectionState.DISCONNECTED:
            return "not connected"
        if self._state is ConnectionState.LOST:
            return f"connection lost ({self._control_reason})"
        if self._state is ConnectionState.STALE:
            return "readings are stale"
        b = self._control_blocker(self._latest)
        if b is not None:
            return b[1]
        if not self._control_ready or self._worker is None or self._worker.c is None:
            return f"control unavailable: {self._control_reason}"
        return None

    def _start_motion(self, kind: str, target: tuple[float, ...], speed: float, accel: float,
                      start: np.ndarray) -> None:
        now = time.monotonic()
        m = _Motion(kind, target, start, speed, accel, now)
        with self._lock:
            old = self._motion
            if old is not None and old.state is MotionState.MOVING:
                old.state, old.message = MotionState.STOPPED, "superseded by a new motion"
            self._motion = m
            blocker = self._motion_blocker()
            if blocker is not None:
                m.state, m.message = MotionState.FAILED, blocker
                return
        before = self._async.op_id if self._async is not None else None
        w = self._worker
        if w is None:
            with self._lock:
                m.state, m.message = MotionState.FAILED, "control unavailable"
            return

        def run(c, io):
            t0 = time.monotonic()
            if kind == "l":
                ok = c.moveL(list(target), speed, accel, True)
            elif kind == "j":
                ok = c.moveJ(list(target), speed, accel, True)
            else:
                ok = c.moveJ_IK(list(target), speed, accel, True)
            rt = time.monotonic() - t0
            stat = c.getAsyncOperationProgressEx()
            self._async = _async_update(self._async, int(stat.operationId()),
                                        bool(stat.isAsyncOperationRunning()))
            return ok, rt

        def done(fut: concurrent.futures.Future) -> None:
            with self._lock:
                if fut.cancelled():
                    if m.state is MotionState.MOVING:
                        m.state, m.message = MotionState.STOPPED, "cancelled before it was sent"
                    return
                exc = fut.exception()
                if exc is not None:
                    if m.state is MotionState.MOVING:
                        m.state, m.message = MotionState.FAILED, f"controller call failed: {exc}"
                    return
                ok, rt = fut.result()
                m.acked_t, m.op_before, m.roundtrip_s = time.monotonic(), before, rt
                self.stats["commands"] += 1
                self.stats["last_command_roundtrip_s"] = rt
                if not ok and m.state is MotionState.MOVING:
                    b = self._control_blocker(self._latest)
                    m.state = MotionState.FAILED
                    m.message = "controller refused the motion" + (f": {b[1]}" if b else "")

        fut = w.submit(f"move{kind.upper()}", run)
        fut.add_done_callback(done)

    @staticmethod
    def _check_args(values: Sequence[float], n: tuple[int, ...], what: str) -> list[float]:
        try:
            v = [float(x) for x in values]
        except (TypeError, ValueError):
            raise ValueError(f"{what}: expected numbers, got {values!r}") from None
        if len(v) not in n or not all(math.isfinite(x) for x in v):
            raise ValueError(f"{what}: expected {' or '.join(map(str, n))} finite numbers, got "
                             f"{values!r}")
        return v

    @staticmethod
    def _check_range(v: float, hi: float, what: str) -> float:
        v = float(v)
        if not (0.0 < v <= hi):
            raise ValueError(f"{what} must be in (0, {hi}], got {v}")
        return v

    def move_l(self, pose: Sequence[float], speed_mps: float, accel_mps2: float) -> None:
        """Start a linear move of the TCP (6 values, or 3 keeping the current orientation)."""
        p = self._check_args(pose, (3, 6), "move_l pose")
        v = self._check_range(speed_mps, TOOL_SPEED_MAX, "move_l speed_mps")
        a = self._check_range(accel_mps2, TOOL_ACCEL_MAX, "move_l accel_mps2")
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        if len(p) == 3:
            p = p + [float(x) for x in st.tcp_pose[3:6]]
        self._start_motion("l", tuple(p), v, a, st.tcp_pose[:3].copy())

    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        """Start a joint move to ``q_rad`` (6 joint angles)."""
        q = self._check_args(q_rad, (6,), "move_j q_rad")
        if any(abs(x) > 2 * math.pi for x in q):
            raise ValueError(f"move_j q_rad: joint angles must be within +/- 2 pi, got {q}")
        v = self._check_range(speed_radps, JOINT_SPEED_MAX, "move_j speed_radps")
        a = self._check_range(accel_radps2, JOINT_ACCEL_MAX, "move_j accel_radps2")
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        self._start_motion("j", tuple(q), v, a, st.q_rad.copy())

    def move_to(self, name: str, joint: bool = False, speed: float | None = None,
                accel: float | None = None) -> None:
        """Move to a named pose of ``config.named_poses``: linearly (moveL), or in joint space
        with the controller's own inverse kinematics (moveJ_IK) when ``joint``."""
        poses = self.cfg.named_poses
        if name not in poses:
            raise KeyError(f"UR controller {self.host}: no named pose {name!r}; known: "
                           f"{', '.join(sorted(poses)) or '(none configured)'}")
        pose = poses[name]
        if not joint:
            self.move_l(pose, speed or self.cfg.default_speed_mps,
                        accel or self.cfg.default_accel_mps2)
            return
        v = self._check_range(speed or self.cfg.default_joint_speed_radps, JOINT_SPEED_MAX,
                              "move_to speed")
        a = self._check_range(accel or self.cfg.default_joint_accel_radps2, JOINT_ACCEL_MAX,
                              "move_to accel")
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        self._start_motion("jik", tuple(pose), v, a, st.tcp_pose[:3].copy())

    def _at_target(self, m: _Motion, st: RobotState) -> tuple[bool, float]:
        """(reached, progress in [0, 1])."""
        if m.kind == "j":
            q1 = np.array(m.target)
            total = float(np.max(np.abs(q1 - m.start)))
            left = float(np.max(np.abs(q1 - st.q_rad)))
            prog = 1.0 if total < 1e-9 else 1.0 - left / total
            return left <= self.cfg.joint_tolerance_rad, min(1.0, max(0.0, prog))
        x1 = np.array(m.target[:3])
        d = x1 - m.start
        total = float(np.linalg.norm(d))
        left = float(np.linalg.norm(x1 - st.tcp_pose[:3]))
        if total < 1e-9:
            prog = 1.0
        else:
            prog = float(np.dot(st.tcp_pose[:3] - m.start, d)) / (total * total)
        return left <= self.cfg.position_tolerance_m, min(1.0, max(0.0, prog))

    def motion_status(self) -> MotionStatus:
        """State of the last commanded motion (never blocks)."""
        with self._lock:
            m = self._motion
            if m is None:
                return MotionStatus(MotionState.IDLE)
            st = self._latest
            if m.state is MotionState.MOVING and st is not None:
                self._update_motion(m, st)
            return MotionStatus(m.state, m.progress, m.target, m.message)

    def _update_motion(self, m: _Motion, st: RobotState) -> None:
        now = time.monotonic()
        reached, prog = self._at_target(m, st)
        m.progress = max(m.progress, prog)
        if self._state is ConnectionState.LOST:
            m.state, m.message = MotionState.FAILED, f"connection lost: {self._control_reason}"
            return
        b = self._control_blocker(st)
        if b is not None and st.t_s >= m.issued_t:
            m.state, m.message = MotionState.FAILED, b[1]
            return
        if m.acked_t is None:
            return
        a = self._async
        if a is None or a.t_s < m.acked_t:
            return
        started = a.op_id != m.op_before
        if a.running and started:
            m.op_seen_running = True
            return
        if a.running:
            return
        if not started and not m.op_seen_running:
            # the finished op is still the previous one: our op not started yet, unless it
            # already came and went between two polls (then the arm is at the target)
            if reached and now - m.acked_t > 0.05:
                m.state, m.progress = MotionState.DONE, 1.0
            return
        # our asynchronous operation has finished
        if reached:
            m.state, m.progress = MotionState.DONE, 1.0
            return
        if st.t_s < a.changed_t + 0.01 and now - a.changed_t < 0.1:
            return  # wait for a reading taken after the finish (the two streams race)
        if m.stop_requested:
            m.state, m.message = MotionState.STOPPED, "stopped"
        else:
            _, prog = self._at_target(m, st)
            m.state = MotionState.FAILED
            m.message = f"motion ended before the target (progress {prog:.2f})"

    def stop(self) -> None:
        """Decelerate and stop the current motion (stopL or stopJ)."""
        with self._lock:
            m = self._motion
            if m is None or m.state is not MotionState.MOVING:
                return
            m.stop_requested = True
            w = self._worker
            if m.acked_t is None and w is not None:
                # not sent yet: drop it from the queue
                with w.cond:
                    for item in list(w.queue):
                        if item[0].startswith("move"):
                            w.queue.remove(item)
                            item[2].cancel()
                if m.acked_t is None and w.busy_since is None:
                    m.state, m.message = MotionState.STOPPED, "stopped before it was sent"
                    return
        if w is None or w.c is None:
            return
        dec = self.cfg.stop_deceleration
        if m.kind == "l":
            w.submit("stopL", lambda c, io: c.stopL(dec, False), front=True)
        else:
            w.submit("stopJ", lambda c, io: c.stopJ(dec, False), front=True)

    # ------------------------------------------------------------------ recovery
    def unlock_protective_stop(self) -> None:
        """Unlock a protective stop through the dashboard. Only after its cause is removed; the
        controller refuses within 5 s of the stop (e-Series)."""
        try:
            with wire.Dashboard(self.host, timeout_s=self.cfg.connect_timeout_s) as db:
                answer = db.command("unlock protective stop")
        except wire.DashboardError as e:
            raise URConnectionError(self.host, str(e)) from None
        if "releasing" not in answer.lower():
            raise URProtectiveStopError(self.host, f"the controller did not unlock: {answer}")

    def recover(self, unlock_protective_stop: bool = False, timeout_s: float = 10.0) -> None:
        """Make motions possible again after a fault, explicitly (never automatic):
        unlock a protective stop if asked, then restart the control script (or rebuild the
        control interface) if it is not running. Raises the error that still blocks."""
        if self._state is ConnectionState.DISCONNECTED:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        deadline = time.monotonic() + timeout_s
        if self._state is not ConnectionState.CONNECTED:
            if not self._wait_state(ConnectionState.CONNECTED, deadline):
                raise URConnectionError(self.host, f"connection is {self._state.value}; "
                                                   "waited for the watchdog to reconnect")
        st = self.read_fresh()
        if st.emergency_stop:
            raise self._control_blocker(st)[0]
        if st.protective_stop:
            if not unlock_protective_stop:
                raise self._control_blocker(st)[0]
            self.unlock_protective_stop()
            if not self._wait(lambda s: not s.protective_stop, deadline - time.monotonic()):
                raise URProtectiveStopError(self.host, "still in protective stop after unlock")
        st = self.read_fresh()
        b = self._control_blocker(st, for_start=True)
        if b is not None:
            raise b[0]
        if self.cfg.read_only:
            return
        w = self._worker
        if w is None or w.c is None:
            err = self._open_control()
            if err is not None:
                raise err
        elif not st.program_running:
            fut = w.submit("reuploadScript", lambda c, io: c.reuploadScript(), front=True)
            try:
                ok = fut.result(max(0.1, deadline - time.monotonic()))
            except concurrent.futures.TimeoutError:
                raise URCommandError(self.host, "reuploadScript() did not return") from None
            if not ok:
                raise URProgramNotRunningError(self.host, "reuploading the control script "
                                                          "failed")
            if not self._wait(lambda s: s.program_running, max(0.1, deadline - time.monotonic())):
                raise URProgramNotRunningError(self.host, "the control script did not start "
                                                          "after reuploading it")
            # reuploadScript() returns once the script is sent, and the control interface reads
            # the controller over its own RTDE connection: until that one sees the script
            # playing too, ur_rtde refuses every motion (runtime_state STOPPED -> false).
            if not self._control_sees_program(w, deadline):
                raise URProgramNotRunningError(self.host, "the control interface does not see "
                                                          "the control script running")
        self._control_ready, self._control_reason = True, ""
        with self._lock:
            m = self._motion
            if m is not None and m.state is not MotionState.MOVING:
                self._motion = None

    def _control_sees_program(self, w: _Worker, deadline: float) -> bool:
        """Poll the control interface's own isProgramRunning() until true or ``deadline``."""
        while True:
            fut = w.submit("isProgramRunning", lambda c, io: bool(c.isProgramRunning()),
                           front=True)
            try:
                if fut.result(max(0.05, deadline - time.monotonic())):
                    return True
            except Exception:  # noqa: BLE001 - a timeout or a dead interface: not running
                return False
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def _wait_state(self, state: ConnectionState, deadline: float) -> bool:
        while time.monotonic() < deadline:
            if self._state is state:
                return True
            time.sleep(0.01)
        return False

    # ------------------------------------------------------------------ speed slider
    def set_speed_slider(self, fraction: float) -> None:
        """Write the pendant's speed slider (0..1). Requires ``enable_speed_slider``; NOT a
        safety function."""
        if not self.cfg.enable_speed_slider:
            raise URConfigError(self.cfg.source, "enable_speed_slider",
                                "speed slider writes are disabled (the slider is not a safety "
                                "function; enable it explicitly to use it)")
        f = float(fraction)
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"speed slider fraction must be in [0, 1], got {fraction!r}")
        w = self._worker
        if w is None or w.io is None:
            raise URConnectionError(self.host, "the IO interface is not connected")
        fut = w.submit("setSpeedSlider", lambda c, io: io.setSpeedSlider(f))
        fut.result(self.cfg.command_timeout_s)
