"""Device interfaces shared by hardware drivers and simulators.

One abstract interface per device kind (robot, human tracker, operator buttons), each with
``connect`` / ``disconnect`` / ``read_latest`` and a context manager. Every reading carries the
time it was taken on the backend's clock (``t_s``), so a consumer can tell its age and refuse a
stale one. The simulators in ``sim_backends`` implement these same interfaces, so the cell
controller cannot tell a simulated cell from hardware.

Nothing in ``drivers`` imports ``runtime``.
"""

from __future__ import annotations

import enum
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


class DeviceError(RuntimeError):
    """A device failed in a way the caller must handle (names the device and the cause)."""


class DeviceNotConnectedError(DeviceError):
    """An operation needs a connected device."""


class Clock(ABC):
    """Time source of a backend: wall-clock on hardware, virtual time in the simulator."""

    @abstractmethod
    def now_s(self) -> float:
        """Current time in seconds (monotonic)."""

    @abstractmethod
    def sleep_until(self, t_s: float) -> None:
        """Block until ``now_s() >= t_s`` (the simulator advances its world instead)."""


class WallClock(Clock):
    """Monotonic wall clock for hardware backends."""

    def now_s(self) -> float:
        return time.monotonic()

    def sleep_until(self, t_s: float) -> None:
        dt = t_s - time.monotonic()
        if dt > 0:
            time.sleep(dt)


class Device(ABC):
    """Base of every device: explicit connect/disconnect and a context manager."""

    name: str = "device"

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def disconnect(self) -> None: ...

    @property
    @abstractmethod
    def is_connected(self) -> bool: ...

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()


class FlagConnection:
    """``connect``/``disconnect``/``is_connected`` for a device with no link to open (the
    simulated devices of ``sim_backends``, the replayed ones of :mod:`drivers.streams`): they
    only set ``self._connected``. Put it first in the bases so its methods satisfy the abstract
    ones; a device that can refuse a connection overrides ``connect``. The class sets
    ``self._connected = False`` in its ``__init__``."""

    _connected: bool

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected


# --------------------------------------------------------------------------- robot


class MotionState(enum.Enum):
    IDLE = "idle"  # no motion commanded since the last one finished
    MOVING = "moving"
    DONE = "done"  # the last commanded motion reached its target
    STOPPED = "stopped"  # stopped by stop() before reaching the target
    FAILED = "failed"  # the controller refused or aborted the motion


@dataclass(frozen=True)
class MotionStatus:
    state: MotionState
    progress: float = 0.0  # fraction of the commanded path done, in [0, 1]
    target: tuple[float, ...] | None = None
    message: str = ""


@dataclass(frozen=True)
class RobotState:
    """One reading of the robot. Positions in the robot base frame, metres and radians."""

    t_s: float  # backend clock time of the reading
    q_rad: np.ndarray  # (6,) measured joint positions
    tcp_pose: np.ndarray  # (6,) x, y, z [m], rx, ry, rz [rad axis-angle] from the controller
    x_r_m: np.ndarray  # (3,) end-effector position used as the learning feature x_r
    speed_scaling: float  # what the robot actually runs at, in [0, 1] (0 in a protective stop)
    speed_slider: float = 1.0  # target speed fraction set on the teach pendant / by rtde_io
    speed_scaling_combined: float = 1.0
    protective_stop: bool = False
    emergency_stop: bool = False
    program_running: bool = True
    robot_mode: int = 7  # UR robot mode, 7 = RUNNING
    safety_mode: int = 1  # UR safety mode, 1 = NORMAL
    runtime_state: int = 2  # UR runtime state, 2 = PLAYING
    digital_inputs: int = 0  # actual_digital_input_bits
    controller_time_s: float = 0.0  # controller's own timestamp
    connected: bool = True

    def age_s(self, now_s: float) -> float:
        return now_s - self.t_s


class Robot(Device):
    """A robot arm that the cell commands by Cartesian poses. The controller applies its own
    safety functions; nothing here bypasses them."""

    name = "robot"

    @abstractmethod
    def read_latest(self) -> RobotState:
        """The newest reading (never blocks)."""

    @abstractmethod
    def move_l(self, pose: Sequence[float], speed_mps: float, accel_mps2: float) -> None:
        """Start a linear move of the TCP to ``pose`` (6 values, or 3 for position only with
        the current orientation). Returns at once; follow it with :meth:`motion_status`."""

    @abstractmethod
    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        """Start a joint move to ``q_rad``. Returns at once."""

    @abstractmethod
    def motion_status(self) -> MotionStatus: ...

    @abstractmethod
    def stop(self) -> None:
        """Decelerate and stop the current motion."""


# --------------------------------------------------------------------------- human tracker


class TrackStatus(enum.Enum):
    OK = "ok"
    NO_PERSON = "no_person"
    STALE = "stale"


@dataclass(frozen=True)
class HumanEstimate:
    """The operator's centroid in the robot base frame, or an explicit reason there is none."""

    t_s: float
    status: TrackStatus
    position_m: np.ndarray | None = None  # (3,) robot base frame
    confidence: float = 0.0  # in [0, 1]
    frame_index: int = -1
    dropped_frames: int = 0  # frames lost since the previous estimate

    @property
    def ok(self) -> bool:
        return self.status is TrackStatus.OK and self.position_m is not None


class HumanTracker(Device):
    name = "human_tracker"

    @abstractmethod
    def read_latest(self) -> HumanEstimate: ...


# --------------------------------------------------------------------------- buttons


@dataclass(frozen=True)
class ButtonEvent:
    """An operator button press (a rising edge after debouncing)."""

    t_s: float
    button: str  # configured name of the button, e.g. "op:packing" or "pause"
    source: str = ""  # "ur_di", "keyboard", "web", "sim"


class ButtonSource(Device):
    name = "buttons"

    @abstractmethod
    def poll(self) -> list[ButtonEvent]:
        """Presses since the previous poll, oldest first (never blocks)."""


@dataclass
class Debouncer:
    """Edge-triggered debouncing of boolean inputs: a press counts once when the input rises and
    has been stable low for ``min_interval_s`` since the previous accepted press."""

    min_interval_s: float = 0.05
    _last_level: dict[str, bool] = field(default_factory=dict)
    _last_press_t: dict[str, float] = field(default_factory=dict)

    def update(self, name: str, level: bool, t_s: float) -> bool:
        prev = self._last_level.get(name, False)
        self._last_level[name] = level
        if level and not prev:
            last = self._last_press_t.get(name)
            if last is None or t_s - last >= self.min_interval_s:
                self._last_press_t[name] = t_s
                return True
        return False
