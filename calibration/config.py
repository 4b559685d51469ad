"""The calibration config file (TOML), checked; errors name the file and the key.

Example (every table optional except ``[safe_box]`` with a real robot)::

    setup = "eye-to-hand"          # or "eye-in-hand"
    mode = "auto"                  # or "manual" (free-drive + button)

    [board]                        # the printed ChArUco board (measure the squares!)
    squares_x = 7
    squares_y = 5
    square_length_m = 0.045
    marker_length_m = 0.034
    dictionary = "DICT_4X4_50"

    [safe_box]                     # TCP positions the robot may visit (base frame, metres)
    min_m = [0.30, -0.25, 0.25]
    max_m = [0.60, 0.25, 0.55]

    [poses]
    count = 20                     # poses used by the solve
    holdout = 5                    # extra poses kept for `calibrate verify`
    seed = 0
    aim_at_m = [1.3, 0.3, 0.8]     # rough camera position (eye-to-hand) / board (eye-in-hand)
    min_tilt_deg = 10.0
    max_tilt_deg = 25.0
    max_roll_deg = 30.0

    [motion]
    speed_mps = 0.10
    accel_mps2 = 0.30
    settle_s = 0.5

    [robot]
    backend = "ur"                 # "ur" (UR5e or the emulator over ur_rtde) or "sim"
    host = "192.168.1.10"

    [camera]
    backend = "realsense"          # or "synthetic" (tests and demos)
    serial = ""                    # empty: the only connected camera
    width = 1280
    height = 720
    fps = 30

    [manual]
    sample_key = " "               # keyboard key that takes a sample
    finish_key = "q"
    ur_digital_input = -1          # >= 0: a UR digital input that takes a sample too

    [solve]
    min_samples = 6
    methods = ["tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li"]
    reject_outliers = true

    [synthetic]                    # only for camera.backend = "synthetic"
    seed = 0
    corner_noise_px = 0.3
    blur_sigma_px = 0.7
    pixel_noise = 2.0
    robot_pose_noise_mm = 0.2
    robot_pose_noise_deg = 0.02
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibration.board import BoardError, BoardSpec
from calibration.poses import PosePlan, SafeBox
from calibration.runner import MotionSettings
from calibration.solver import METHODS, SolveOptions
from drivers.perception.extrinsics import SETUPS
from drivers.tomlfile import read_toml


class CalibConfigError(ValueError):
    """A bad calibration config; names the file and the key."""

    def __init__(self, source: str, key: str, message: str) -> None:
        super().__init__(f"{source}: {key}: {message}")


@dataclass
class SyntheticSettings:
    seed: int = 0
    corner_noise_px: float = 0.3
    blur_sigma_px: float = 0.7
    pixel_noise: float = 2.0
    robot_pose_noise_mm: float = 0.2
    robot_pose_noise_deg: float = 0.02


@dataclass
class CalibConfig:
    source: str = "<defaults>"
    setup: str = "eye-to-hand"
    mode: str = "auto"
    board: BoardSpec | None = None  # None: the synthetic scene's, or the default board
    safe_box: SafeBox | None = None
    aim_at_m: tuple[float, float, float] | None = None
    plan: PosePlan = field(default_factory=PosePlan)
    motion: MotionSettings = field(default_factory=MotionSettings)
    robot_backend: str = "ur"
    robot_host: str = ""
    camera_backend: str = "realsense"
    camera_serial: str = ""
    camera_size: tuple[int, int] = (1280, 720)
    camera_fps: int = 30
    sample_key: str = " "
    finish_key: str = "q"
    ur_digital_input: int = -1
    solve: SolveOptions = field(default_factory=SolveOptions)
    synthetic: SyntheticSettings = field(default_factory=SyntheticSettings)


class _T:
    """Typed reads from one TOML table."""

    def __init__(self, src: str, table: Any, prefix: str) -> None:
        if not isinstance(table, dict):
            raise CalibConfigError(src, prefix.rstrip(".") or "(top level)",
                                   f"expected a table, got {type(table).__name__}")
        self.src, self.t, self.prefix = src, table, prefix

    def err(self, key: str, msg: str) -> CalibConfigError:
        return CalibConfigError(self.src, self.prefix + key, msg)

    def allow(self, keys: set[str]) -> None:
        extra = sorted(set(self.t) - keys)
        if extra:
            raise self.err(extra[0], f"unknown key (allowed: {', '.join(sorted(keys))})")

    def num(self, key: str, default: float, lo: float | None = None,
            strict: bool = False) -> float:
        v = self.t.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.err(key, f"expected a number, got {v!r}")
        if lo is not None and (v <= lo if strict else v < lo):
            raise self.err(key, f"expected a number {'>' if strict else '>='} {lo}, got {v}")
        return float(v)

    def int(self, key: str, default: int, lo: int | None = None) -> int:
        v = self.t.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(key, f"expected an integer, got {v!r}")
        if lo is not None and v < lo:
            raise self.err(key, f"expected an integer >= {lo}, got {v}")
        return v

    def str(self, key: str, default: str, choices: tuple[str, ...] = ()) -> str:
        v = self.t.get(key, default)
        if not isinstance(v, str):
            raise self.err(key, f"expected a string, got {v!r}")
        if choices and v not in choices:
            raise self.err(key, f"expected one of {', '.join(choices)}; got {v!r}")
        return v

    def bool(self, key: str, default: bool) -> bool:
        v = self.t.get(key, default)
        if not isinstance(v, bool):
            raise self.err(key, f"expected true or false, got {v!r}")
        return v

    def xyz(self, key: str) -> tuple[float, float, float]:
        v = self.t.get(key)
        if not isinstance(v, list) or len(v) != 3 or any(
                isinstance(x, bool) or not isinstance(x, int | float) for x in v):
            raise self.err(key, f"expected [x, y, z] in metres, got {v!r}")
        return (float(v[0]), float(v[1]), float(v[2]))


def parse_config(data: dict[str, Any], source: str) -> CalibConfig:
    top = _T(source, data, "")
    top.allow({"setup", "mode", "board", "safe_box", "poses", "motion", "robot", "camera",
               "manual", "solve", "synthetic"})
    cfg = CalibConfig(source=source)
    cfg.setup = top.str("setup", cfg.setup, SETUPS)
    cfg.mode = top.str("mode", cfg.mode, ("auto", "manual"))
    if "board" in data:
        try:
            cfg.board = BoardSpec.from_dict(data["board"], source)
        except BoardError as e:
            raise ValueError(str(e)) from None
    if "safe_box" in data:
        t = _T(source, data["safe_box"], "safe_box.")
        t.allow({"min_m", "max_m"})
        try:
            cfg.safe_box = SafeBox(t.xyz("min_m"), t.xyz("max_m"))
        except ValueError as e:
            raise t.err("max_m", str(e)) from None
    t = _T(source, data.get("poses", {}), "poses.")
    t.allow({"count", "holdout", "seed", "aim_at_m", "min_tilt_deg", "max_tilt_deg",
             "max_roll_deg"})
    d = PosePlan()
    cfg.plan = PosePlan(count=t.int("count", d.count, 1), holdout=t.int("holdout", d.holdout, 0),
                        seed=t.int("seed", d.seed, 0),
                        min_tilt_deg=t.num("min_tilt_deg", d.min_tilt_deg, 0.0),
                        max_tilt_deg=t.num("max_tilt_deg", d.max_tilt_deg, 0.0),
                        max_roll_deg=t.num("max_roll_deg", d.max_roll_deg, 0.0))
    if cfg.plan.max_tilt_deg < cfg.plan.min_tilt_deg:
        raise t.err("max_tilt_deg", f"must be >= min_tilt_deg ({cfg.plan.min_tilt_deg})")
    if "aim_at_m" in t.t:
        cfg.aim_at_m = t.xyz("aim_at_m")
    t = _T(source, data.get("motion", {}), "motion.")
    t.allow({"speed_mps", "accel_mps2", "settle_s"})
    m = MotionSettings()
    cfg.motion = MotionSettings(speed_mps=t.num("speed_mps", m.speed_mps, 0.0, strict=True),
                                accel_mps2=t.num("accel_mps2", m.accel_mps2, 0.0, strict=True),
                                settle_s=t.num("settle_s", m.settle_s, 0.0))
    if cfg.motion.speed_mps > 0.25:
        raise t.err("speed_mps", f"calibration moves are limited to 0.25 m/s, got "
                    f"{cfg.motion.speed_mps}")
    t = _T(source, data.get("robot", {}), "robot.")
    t.allow({"backend", "host"})
    cfg.robot_backend = t.str("backend", cfg.robot_backend, ("ur", "sim"))
    cfg.robot_host = t.str("host", "")
    t = _T(source, data.get("camera", {}), "camera.")
    t.allow({"backend", "serial", "width", "height", "fps"})
    cfg.camera_backend = t.str("backend", cfg.camera_backend, ("realsense", "synthetic"))
    cfg.camera_serial = t.str("serial", "")
    cfg.camera_size = (t.int("width", 1280, 1), t.int("height", 720, 1))
    cfg.camera_fps = t.int("fps", 30, 1)
    t = _T(source, data.get("manual", {}), "manual.")
    t.allow({"sample_key", "finish_key", "ur_digital_input"})
    cfg.sample_key = t.str("sample_key", cfg.sample_key)
    cfg.finish_key = t.str("finish_key", cfg.finish_key)
    for k in ("sample_key", "finish_key"):
        if len(getattr(cfg, k)) != 1:
            raise t.err(k, "expected a single character")
    cfg.ur_digital_input = t.int("ur_digital_input", -1, -1)
    t = _T(source, data.get("solve", {}), "solve.")
    t.allow({"min_samples", "methods", "reject_outliers"})
    methods = t.t.get("methods", list(METHODS))
    if not isinstance(methods, list) or not methods or any(m not in METHODS for m in methods):
        raise t.err("methods", f"expected a list from {', '.join(METHODS)}, got {methods!r}")
    try:
        cfg.solve = SolveOptions(methods=tuple(methods), min_samples=t.int("min_samples", 6, 3),
                                 reject_outliers=t.bool("reject_outliers", True))
    except ValueError as e:
        raise t.err("min_samples", str(e)) from None
    t = _T(source, data.get("synthetic", {}), "synthetic.")
    s = SyntheticSettings()
    t.allow(set(s.__dataclass_fields__))
    cfg.synthetic = SyntheticSettings(
        seed=t.int("seed", s.seed, 0),
        corner_noise_px=t.num("corner_noise_px", s.corner_noise_px, 0),
        blur_sigma_px=t.num("blur_sigma_px", s.blur_sigma_px, 0),
        pixel_noise=t.num("pixel_noise", s.pixel_noise, 0),
        robot_pose_noise_mm=t.num("robot_pose_noise_mm", s.robot_pose_noise_mm, 0),
        robot_pose_noise_deg=t.num("robot_pose_noise_deg", s.robot_pose_noise_deg, 0))
    return cfg


def load_config(path: str | Path) -> CalibConfig:
    return parse_config(read_toml(path, CalibConfigError), str(Path(path)))
