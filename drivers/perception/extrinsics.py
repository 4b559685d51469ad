"""The camera-to-robot transform file: what calibration writes and perception reads.

The calibration tool (``hrc-cell calibrate``) measures where the camera is relative to the robot
and writes one JSON file; the human tracker loads it to turn camera-frame points into robot
base-frame points. This module is the only place that reads or writes that file, so both sides
agree on it.

Format (``version`` 1), one JSON object::

    {
      "format": "hrc-cell/camera-to-robot",     # exactly this string
      "version": 1,                             # integer; only 1 exists
      "setup": "eye-to-hand",                   # or "eye-in-hand"
      "T_base_camera": [[r, r, r, tx],          # 4x4 homogeneous transform, row-major nested
                        [r, r, r, ty],          # lists: p_base = T_base_camera @ [p_camera, 1]
                        [r, r, r, tz],          # (camera-frame point -> robot base frame),
                        [0, 0, 0, 1]],          # metres; rotation orthonormal with det +1
      "camera": {
        "serial": "123456789012",               # RealSense serial (string, may be "" if unknown)
        "intrinsics": {                         # colour stream intrinsics used in calibration
          "width": 640, "height": 480,          # pixels, integers > 0
          "fx": 615.0, "fy": 615.0,             # focal lengths in pixels, > 0
          "ppx": 320.0, "ppy": 240.0,           # principal point in pixels
          "model": "brown_conrady",             # distortion model name (as librealsense says)
          "coeffs": [0, 0, 0, 0, 0]             # exactly 5 distortion coefficients
        }
      },
      "method": "tsai",                         # how it was obtained (free text, non-empty)
      "date": "2025-01-31T12:00:00+00:00",      # ISO-8601 date or date-time
      "residuals": {"translation_mm": 1.2,      # calibration residuals, >= 0
                    "rotation_deg": 0.1},
      "n_samples": 15,                          # integer >= 0 (poses used; 0 = hand-measured)
      "extra": {}                               # optional: any other metadata (object)
    }

Camera frame = the RealSense colour optical frame: x right, y down, z forward (out of the lens),
metres; this is the frame ``rs2_deproject_pixel_to_point`` returns with the colour intrinsics.

For ``"eye-in-hand"`` the transform is the camera relative to the *flange/TCP* at the time the
point is measured; the tracker only supports ``"eye-to-hand"`` (the camera fixed in the cell),
and says so if given the other.

Validation: a rotation part is accepted when ``max|R^T R - I| <= 1e-3`` and
``|det R - 1| <= 1e-3`` (rounded hand-written numbers pass; a mirror or a scaled matrix does
not), the last row must be ``[0, 0, 0, 1]`` within 1e-6, and every number must be finite.
Unknown top-level keys are refused (a typo would otherwise be silently ignored): put extra
metadata under ``"extra"``. Every error is an :class:`ExtrinsicsError` naming the file and the
field, e.g. ``cam.json: T_base_camera: rotation is not orthonormal (max|R^T R - I| = 0.2)``.

``save`` writes to a temporary file next to the target and renames it, so a crash never leaves
a half-written transform file.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.durable import replace_file

FORMAT = "hrc-cell/camera-to-robot"
VERSION = 1
SETUPS = ("eye-to-hand", "eye-in-hand")
ORTHONORMAL_TOL = 1e-3
LAST_ROW_TOL = 1e-6

_TOP_KEYS = {
    "format",
    "version",
    "setup",
    "T_base_camera",
    "camera",
    "method",
    "date",
    "residuals",
    "n_samples",
    "extra",
}


class ExtrinsicsError(ValueError):
    """A bad camera-to-robot transform file; the message names the file and the field."""

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source, self.key = source, key
        super().__init__(f"{source}: {key}: {message}")


# --------------------------------------------------------------------------- typed content


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one stream (pixels), with librealsense's distortion naming."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "brown_conrady"
    coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "ppx": float(self.ppx),
            "ppy": float(self.ppy),
            "model": str(self.model),
            "coeffs": [float(c) for c in self.coeffs],
        }

    @classmethod
    def from_rs(cls, intr: Any) -> CameraIntrinsics:
        """From a ``pyrealsense2.intrinsics`` object."""
        model = str(intr.model).split(".")[-1]
        return cls(
            int(intr.width),
            int(intr.height),
            float(intr.fx),
            float(intr.fy),
            float(intr.ppx),
            float(intr.ppy),
            model,
            tuple(float(c) for c in list(intr.coeffs)[:5]),  # type: ignore[arg-type]
        )

    def camera_matrix(self) -> np.ndarray:
        """3x3 K matrix (OpenCV convention)."""
        return np.array(
            [[self.fx, 0.0, self.ppx], [0.0, self.fy, self.ppy], [0.0, 0.0, 1.0]], dtype=float
        )


@dataclass(frozen=True)
class CalibrationResiduals:
    translation_mm: float
    rotation_deg: float


@dataclass
class CameraExtrinsics:
    """Contents of a camera-to-robot transform file (see the module docstring for the format).

    ``T_base_camera`` maps camera-frame points (metres) to the robot base frame.
    """

    T_base_camera: np.ndarray
    intrinsics: CameraIntrinsics
    serial: str = ""
    setup: str = "eye-to-hand"
    method: str = "manual"
    date: str = field(
        default_factory=lambda: _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    )
    residuals: CalibrationResiduals = field(
        default_factory=lambda: CalibrationResiduals(0.0, 0.0)
    )
    n_samples: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    source: str = field(default="", compare=False)  # file it was loaded from (for messages)

    def __post_init__(self) -> None:
        self.T_base_camera = _check_transform("<CameraExtrinsics>", self.T_base_camera)
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise ExtrinsicsError(
                "<CameraExtrinsics>", "camera.intrinsics", "expected a CameraIntrinsics"
            )
        if self.setup not in SETUPS:
            raise ExtrinsicsError("<CameraExtrinsics>", "setup", f"expected one of {SETUPS}")

    # ------------------------------------------------------------------ geometry

    @property
    def rotation(self) -> np.ndarray:
        return self.T_base_camera[:3, :3].copy()

    @property
    def translation_m(self) -> np.ndarray:
        return self.T_base_camera[:3, 3].copy()

    def camera_to_base(self, points_camera_m: np.ndarray) -> np.ndarray:
        """Map (3,) or (N, 3) camera-frame points to the robot base frame."""
        p = np.asarray(points_camera_m, dtype=float)
        out = p @ self.T_base_camera[:3, :3].T + self.T_base_camera[:3, 3]
        return out

    def base_to_camera(self, points_base_m: np.ndarray) -> np.ndarray:
        """Map (3,) or (N, 3) robot base-frame points to the camera frame."""
        p = np.asarray(points_base_m, dtype=float)
        R, t = self.T_base_camera[:3, :3], self.T_base_camera[:3, 3]
        return (p - t) @ R

    @staticmethod
    def from_rotation_translation(
        rotation: np.ndarray,
        translation_m: np.ndarray,
        intrinsics: CameraIntrinsics,
        **kwargs: Any,
    ) -> CameraExtrinsics:
        T = np.eye(4)
        T[:3, :3] = np.asarray(rotation, dtype=float)
        T[:3, 3] = np.asarray(translation_m, dtype=float).reshape(3)
        return CameraExtrinsics(T_base_camera=T, intrinsics=intrinsics, **kwargs)

    # ------------------------------------------------------------------ file I/O

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "setup": self.setup,
            "T_base_camera": [[float(v) for v in row] for row in self.T_base_camera],
            "camera": {
                "serial": str(self.serial),
                "intrinsics": self.intrinsics.to_dict(),
            },
            "method": str(self.method),
            "date": str(self.date),
            "residuals": {
                "translation_mm": float(self.residuals.translation_mm),
                "rotation_deg": float(self.residuals.rotation_deg),
            },
            "n_samples": int(self.n_samples),
        }
        if self.extra:
            d["extra"] = self.extra
        return d

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Validate and write atomically (temporary file + rename). Returns the path."""
        path = Path(path)
        d = self.to_dict()
        # Round-trip through the loader's checks so an invalid object is never written.
        _from_dict(str(path), json.loads(json.dumps(d)))
        path.parent.mkdir(parents=True, exist_ok=True)
        return replace_file(path, json.dumps(d, indent=2) + "\n")  # temporary, fsync, rename

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CameraExtrinsics:
        """Read and validate a transform file; raises :class:`ExtrinsicsError` naming the
        file and the field on any problem (missing file, bad JSON, wrong shape or type)."""
        src = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ExtrinsicsError(src, "<file>", "no such file") from None
        except OSError as e:
            raise ExtrinsicsError(src, "<file>", f"cannot read: {e}") from None
        except UnicodeDecodeError as e:
            raise ExtrinsicsError(src, "<file>", f"not UTF-8 text: byte "
                                  f"0x{e.object[e.start]:02x} at offset {e.start}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ExtrinsicsError(
                src, "<json>", f"not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})"
            ) from None
        ext = _from_dict(src, data)
        ext.source = src
        return ext


# --------------------------------------------------------------------------- validation


def _type_name(v: Any) -> str:
    return "null" if v is None else type(v).__name__


def _get(src: str, d: dict[str, Any], key: str, prefix: str = "") -> Any:
    if key not in d:
        raise ExtrinsicsError(src, prefix + key, "missing")
    return d[key]


def _number(src: str, key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ExtrinsicsError(src, key, f"expected a number, got {_type_name(v)} {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise ExtrinsicsError(src, key, f"expected a finite number, got {v!r}")
    return f


def _integer(src: str, key: str, v: Any, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ExtrinsicsError(src, key, f"expected an integer, got {_type_name(v)} {v!r}")
    if v < minimum:
        raise ExtrinsicsError(src, key, f"expected an integer >= {minimum}, got {v}")
    return v


def _string(src: str, key: str, v: Any, nonempty: bool = False) -> str:
    if not isinstance(v, str):
        raise ExtrinsicsError(src, key, f"expected a string, got {_type_name(v)} {v!r}")
    if nonempty and not v.strip():
        raise ExtrinsicsError(src, key, "expected a non-empty string")
    return v


def _obj(src: str, key: str, v: Any) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise ExtrinsicsError(src, key, f"expected an object, got {_type_name(v)}")
    return v


def _check_transform(src: str, T: Any, key: str = "T_base_camera") -> np.ndarray:
    if isinstance(T, np.ndarray):
        arr = T.astype(float)
        if arr.shape != (4, 4):
            raise ExtrinsicsError(src, key, f"expected a 4x4 matrix, got shape {arr.shape}")
    else:
        if not isinstance(T, list) or len(T) != 4:
            n = len(T) if isinstance(T, list) else _type_name(T)
            raise ExtrinsicsError(src, key, f"expected a list of 4 rows, got {n}")
        rows = []
        for i, row in enumerate(T):
            if not isinstance(row, list) or len(row) != 4:
                n = len(row) if isinstance(row, list) else _type_name(row)
                raise ExtrinsicsError(src, f"{key}[{i}]", f"expected a row of 4 numbers, got {n}")
            rows.append([_number(src, f"{key}[{i}][{j}]", v) for j, v in enumerate(row)])
        arr = np.array(rows, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ExtrinsicsError(src, key, "contains a non-finite number")
    if np.max(np.abs(arr[3] - [0.0, 0.0, 0.0, 1.0])) > LAST_ROW_TOL:
        raise ExtrinsicsError(src, f"{key}[3]", f"expected [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    ortho_err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if ortho_err > ORTHONORMAL_TOL:
        raise ExtrinsicsError(
            src, key, f"rotation is not orthonormal (max|R^T R - I| = {ortho_err:.3g})"
        )
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ORTHONORMAL_TOL:
        raise ExtrinsicsError(
            src, key, f"rotation has det {det:.6g}, expected +1 (a reflection is not a pose)"
        )
    return arr


def _intrinsics(src: str, v: Any) -> CameraIntrinsics:
    k = "camera.intrinsics."
    d = _obj(src, "camera.intrinsics", v)
    width = _integer(src, k + "width", _get(src, d, "width", k), 1)
    height = _integer(src, k + "height", _get(src, d, "height", k), 1)
    fx = _number(src, k + "fx", _get(src, d, "fx", k))
    fy = _number(src, k + "fy", _get(src, d, "fy", k))
    for name, val in (("fx", fx), ("fy", fy)):
        if val <= 0:
            raise ExtrinsicsError(src, k + name, f"expected a focal length > 0, got {val}")
    ppx = _number(src, k + "ppx", _get(src, d, "ppx", k))
    ppy = _number(src, k + "ppy", _get(src, d, "ppy", k))
    model = _string(src, k + "model", _get(src, d, "model", k), nonempty=True)
    coeffs_v = _get(src, d, "coeffs", k)
    if not isinstance(coeffs_v, list) or len(coeffs_v) != 5:
        n = len(coeffs_v) if isinstance(coeffs_v, list) else _type_name(coeffs_v)
        raise ExtrinsicsError(src, k + "coeffs", f"expected a list of 5 numbers, got {n}")
    coeffs = tuple(_number(src, f"{k}coeffs[{i}]", c) for i, c in enumerate(coeffs_v))
    return CameraIntrinsics(width, height, fx, fy, ppx, ppy, model, coeffs)  # type: ignore[arg-type]


def _from_dict(src: str, data: Any) -> CameraExtrinsics:
    d = _obj(src, "<top level>", data)
    unknown = sorted(set(d) - _TOP_KEYS)
    if unknown:
        raise ExtrinsicsError(
            src, unknown[0] if unknown[0].strip() == unknown[0] != "" else repr(unknown[0]),
            "unknown key (put additional metadata under \"extra\")"
        )
    fmt = _get(src, d, "format")
    if fmt != FORMAT:
        raise ExtrinsicsError(src, "format", f"expected {FORMAT!r}, got {fmt!r}")
    version = _integer(src, "version", _get(src, d, "version"), 1)
    if version != VERSION:
        raise ExtrinsicsError(src, "version", f"unsupported version {version} (known: {VERSION})")
    setup = _string(src, "setup", _get(src, d, "setup"))
    if setup not in SETUPS:
        raise ExtrinsicsError(src, "setup", f"expected one of {list(SETUPS)}, got {setup!r}")
    T = _check_transform(src, _get(src, d, "T_base_camera"))
    cam = _obj(src, "camera", _get(src, d, "camera"))
    serial = _string(src, "camera.serial", _get(src, cam, "serial", "camera."))
    intr = _intrinsics(src, _get(src, cam, "intrinsics", "camera."))
    method = _string(src, "method", _get(src, d, "method"), nonempty=True)
    date = _string(src, "date", _get(src, d, "date"))
    try:
        _dt.datetime.fromisoformat(date)
    except ValueError:
        raise ExtrinsicsError(src, "date", f"expected an ISO-8601 date, got {date!r}") from None
    res = _obj(src, "residuals", _get(src, d, "residuals"))
    residuals = []
    for name in ("translation_mm", "rotation_deg"):
        val = _number(src, "residuals." + name, _get(src, res, name, "residuals."))
        if val < 0:
            raise ExtrinsicsError(src, "residuals." + name, f"expected >= 0, got {val}")
        residuals.append(val)
    n_samples = _integer(src, "n_samples", _get(src, d, "n_samples"), 0)
    extra = _obj(src, "extra", d.get("extra", {}))
    return CameraExtrinsics(
        T_base_camera=T,
        serial=serial,
        intrinsics=intr,
        setup=setup,
        method=method,
        date=date,
        residuals=CalibrationResiduals(*residuals),
        n_samples=n_samples,
        extra=extra,
    )


def load_extrinsics(path: str | os.PathLike[str]) -> CameraExtrinsics:
    """Shorthand for :meth:`CameraExtrinsics.load`."""
    return CameraExtrinsics.load(path)
