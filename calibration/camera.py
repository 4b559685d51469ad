"""Camera model and frame sources for calibration.

Intrinsics are :class:`drivers.perception.extrinsics.CameraIntrinsics` (librealsense naming of
the distortion models), the same object that goes into the result file. This module maps
between distorted image pixels and ideal (distortion-free) pinhole pixels for the models a
RealSense colour stream reports:

- ``none`` (or all coefficients zero): a pinhole camera;
- ``brown_conrady``: OpenCV's model, ``coeffs = [k1, k2, p1, p2, k3]``, distorts ideal points;
- ``inverse_brown_conrady``: the same polynomial applied to *distorted* points gives ideal ones
  (what librealsense's ``rs2_deproject_pixel_to_point`` does);
- ``modified_brown_conrady``: librealsense's variant (tangential terms on the radially
  distorted point).

Detection works in image pixels; PnP and the hand-eye solve use ideal pixels with ``K`` and no
distortion, so every model is handled in one place.

A *frame source* is anything with ``serial: str``, ``intrinsics: CameraIntrinsics`` and
``capture() -> np.ndarray`` (an 8-bit grey or BGR image): the RealSense colour stream
(:class:`RealSenseColor`) on the cell, :class:`sim_backends.charuco_render.SyntheticCamera` in
tests.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from drivers.perception.extrinsics import CameraIntrinsics

MODELS = ("none", "brown_conrady", "inverse_brown_conrady", "modified_brown_conrady")


class CameraModelError(ValueError):
    """Intrinsics this tool cannot use (e.g. a fisheye model)."""


class FrameSource(Protocol):
    serial: str
    intrinsics: CameraIntrinsics

    def capture(self) -> np.ndarray: ...


def _check_model(intr: CameraIntrinsics) -> str:
    model = intr.model
    if all(c == 0.0 for c in intr.coeffs):
        return "none"
    if model not in MODELS:
        raise CameraModelError(
            f"camera.intrinsics.model: distortion model {model!r} is not supported for "
            f"calibration (supported: {', '.join(MODELS)})")
    return model


def _poly(c: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Brown-Conrady polynomial (radial k1 k2 k3, tangential p1 p2) on normalised points."""
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
    xo = x * f + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x)
    yo = y * f + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
    return xo, yo


def _modified(c: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
    x, y = x * f, y * f
    xo = x + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x)
    yo = y + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
    return xo, yo


def _invert(fwd, c: np.ndarray, xd: np.ndarray, yd: np.ndarray,
            iterations: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Solve fwd(x, y) = (xd, yd) by fixed-point iteration (moderate distortion)."""
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        fx, fy = fwd(c, x, y)
        x = x + (xd - fx)
        y = y + (yd - fy)
    return x, y


def _normalise(intr: CameraIntrinsics, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (px[:, 0] - intr.ppx) / intr.fx, (px[:, 1] - intr.ppy) / intr.fy


def _pixels(intr: CameraIntrinsics, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.stack([x * intr.fx + intr.ppx, y * intr.fy + intr.ppy], axis=-1)


def _remap(intr: CameraIntrinsics, px: np.ndarray, to_image: bool) -> np.ndarray:
    """Ideal -> image pixels (``to_image``) or back. Each model's polynomial is closed-form in
    one direction (ideal -> image, but image -> ideal for ``inverse_brown_conrady``) and is
    inverted by fixed-point iteration in the other."""
    px = np.asarray(px, dtype=float).reshape(-1, 2)
    model = _check_model(intr)
    if model == "none":
        return px.copy()
    c = np.asarray(intr.coeffs, dtype=float)
    x, y = _normalise(intr, px)
    fwd = _modified if model == "modified_brown_conrady" else _poly
    if (model != "inverse_brown_conrady") == to_image:
        x, y = fwd(c, x, y)
    else:
        x, y = _invert(fwd, c, x, y)
    return _pixels(intr, x, y)


def undistort_pixels(intr: CameraIntrinsics, px: np.ndarray) -> np.ndarray:
    """(N, 2) image pixels -> (N, 2) ideal pinhole pixels (same K, no distortion)."""
    return _remap(intr, px, to_image=False)


def distort_pixels(intr: CameraIntrinsics, px: np.ndarray) -> np.ndarray:
    """(N, 2) ideal pinhole pixels -> (N, 2) image pixels (the inverse of
    :func:`undistort_pixels`)."""
    return _remap(intr, px, to_image=True)


def project(intr: CameraIntrinsics, T_cam_obj: np.ndarray, pts_obj: np.ndarray,
            distort: bool = False) -> np.ndarray:
    """Project (N, 3) object points seen at pose ``T_cam_obj`` to (N, 2) pixels (ideal
    pixels unless ``distort``). Points behind the camera come out as NaN."""
    p = np.asarray(pts_obj, dtype=float).reshape(-1, 3) @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intr.fx * p[:, 0] / z + intr.ppx, intr.fy * p[:, 1] / z + intr.ppy], -1)
    uv[z <= 1e-6] = np.nan
    return distort_pixels(intr, uv) if distort else uv


# --------------------------------------------------------------------------- RealSense


class RealSenseColor:
    """The colour stream of a RealSense camera (live, by serial) as a frame source.

    ``capture()`` returns the newest colour frame after letting auto-exposure settle; the
    intrinsics are the factory calibration of the stream that runs.
    """

    def __init__(self, serial: str = "", width: int = 1280, height: int = 720,
                 fps: int = 30, warmup_frames: int = 30) -> None:
        import pyrealsense2 as rs

        self._rs = rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.bgr8, fps)
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as e:
            raise RuntimeError(
                f"RealSense {serial or '(any)'}: cannot start colour {width}x{height}@{fps}: {e}"
            ) from None
        dev = profile.get_device()
        self.serial = dev.get_info(rs.camera_info.serial_number)
        stream = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self.intrinsics = CameraIntrinsics.from_rs(stream.get_intrinsics())
        for _ in range(warmup_frames):
            self._pipe.wait_for_frames(5000)

    def capture(self) -> np.ndarray:
        # drop what is queued so the frame is taken after the robot stopped
        for _ in range(3):
            frames = self._pipe.wait_for_frames(5000)
        color = frames.get_color_frame()
        if not color:
            raise RuntimeError(f"RealSense {self.serial}: no colour frame")
        return np.asanyarray(color.get_data()).copy()

    def close(self) -> None:
        self._pipe.stop()

    def __enter__(self) -> RealSenseColor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def intrinsics_from_dict(d: Any, source: str, key: str = "camera.intrinsics") -> CameraIntrinsics:
    """Checked :class:`CameraIntrinsics` from its JSON/TOML form (the result file's
    ``camera.intrinsics`` object); errors name ``source`` and the field."""
    if not isinstance(d, dict):
        raise CameraModelError(f"{source}: {key}: expected an object, got {type(d).__name__}")

    def num(name: str, positive: bool = False) -> float:
        v = d.get(name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            raise CameraModelError(f"{source}: {key}.{name}: expected a number, got {v!r}")
        if positive and v <= 0:
            raise CameraModelError(f"{source}: {key}.{name}: expected a number > 0, got {v}")
        return float(v)

    for name in ("width", "height"):
        v = d.get(name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise CameraModelError(f"{source}: {key}.{name}: expected an integer >= 1, "
                                   f"got {v!r}")
    model = d.get("model", "brown_conrady")
    if not isinstance(model, str) or not model:
        raise CameraModelError(f"{source}: {key}.model: expected a model name, got {model!r}")
    coeffs = d.get("coeffs", [0.0] * 5)
    if not isinstance(coeffs, list) or len(coeffs) != 5 or any(
            isinstance(c, bool) or not isinstance(c, int | float) for c in coeffs):
        raise CameraModelError(f"{source}: {key}.coeffs: expected 5 numbers, got {coeffs!r}")
    return CameraIntrinsics(int(d["width"]), int(d["height"]), num("fx", True), num("fy", True),
                            num("ppx"), num("ppy"), model,
                            tuple(float(c) for c in coeffs))  # type: ignore[arg-type]
