"""Settings of one UR arm (:class:`URRobotConfig`, validated field by field, errors naming
the source and the field) and a cell's named TCP poses; used by :mod:`drivers.ur.driver`."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from drivers.ur.errors import URConfigError
from drivers.ur.kinematics import DH_PARAMETERS

# ur_rtde's argument limits (it raises range_error outside them)
TOOL_SPEED_MAX, TOOL_ACCEL_MAX = 3.0, 150.0
JOINT_SPEED_MAX, JOINT_ACCEL_MAX = 3.14, 40.0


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
    enable_speed_slider: bool = False  # NOT a safety function; see drivers/ur/driver.py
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
            if not isinstance(kwargs["tcp_offset"], list | tuple):
                raise URConfigError(source, f"{prefix}tcp_offset",
                                    f"expected 6 numbers, got {kwargs['tcp_offset']!r}")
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
