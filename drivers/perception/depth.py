"""Robust depth at a pixel, and pixel + depth -> 3D point (deprojection).

:func:`sample_depth` reads a small square patch of the aligned depth image around a landmark
and returns one depth, or ``None`` when the patch cannot be trusted:

1. pixels with no measurement (0) or outside ``[min_depth_m, max_depth_m]`` are dropped;
2. if fewer than ``min_valid_fraction`` of the patch remain -> ``None`` (a hole never becomes a
   point at zero depth);
3. the remaining depths are split into surfaces at gaps larger than ``max(gap_m, gap_rel*z)``
   (a patch on the edge of the body also sees the wall behind it);
4. the *nearest* surface holding at least ``min_surface_fraction`` of the valid pixels is the
   one the landmark is on (the body is in front of its background); its median is the depth
   and its median absolute deviation the spread (noise outliers are thus rejected twice: by
   the split and by the median).

:func:`deproject` is librealsense's ``rs2_deproject_pixel_to_point``: a pinhole model in numpy
when the distortion coefficients are all zero (the D435i colour stream's case), and
pyrealsense2's own function otherwise (imported only then).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.perception.extrinsics import CameraIntrinsics


@dataclass(frozen=True)
class DepthSamplingConfig:
    patch_radius_px: int = 4  # the patch is (2r+1)^2 pixels
    min_valid_fraction: float = 0.25
    min_surface_fraction: float = 0.3
    gap_m: float = 0.08
    gap_rel: float = 0.04
    min_depth_m: float = 0.2
    max_depth_m: float = 8.0


@dataclass(frozen=True)
class DepthSample:
    z_m: float
    spread_m: float  # median absolute deviation of the chosen surface
    valid_fraction: float  # of the patch, after dropping zeros and out-of-range values
    n_pixels: int


def patch_bounds(shape: tuple[int, ...], u: float, v: float, r: int
                 ) -> tuple[int, int, int, int] | None:
    """The patch :func:`sample_depth` reads around pixel ``(u, v)`` of an image of ``shape``:
    ``(u0, u1, v0, v1)``, clipped to the image, or ``None`` when the pixel is outside."""
    h, w = shape[0], shape[1]
    ui, vi = int(round(u)), int(round(v))
    if not (0 <= ui < w and 0 <= vi < h):
        return None
    return max(0, ui - r), min(w, ui + r + 1), max(0, vi - r), min(h, vi + r + 1)


def _median_sorted(s: np.ndarray) -> float:
    """``np.median`` of an ascending array (the same value, without its generic machinery)."""
    m = s.size // 2
    return float(s[m]) if s.size % 2 else float((s[m - 1] + s[m]) / 2.0)


def sample_depth(
    depth_m: np.ndarray, u: float, v: float, cfg: DepthSamplingConfig | None = None
) -> DepthSample | None:
    """Depth (metres) under pixel ``(u, v)`` of an aligned depth image, or ``None``."""
    cfg = cfg or DepthSamplingConfig()
    box = patch_bounds(depth_m.shape, u, v, cfg.patch_radius_px)
    if box is None:
        return None
    u0, u1, v0, v1 = box
    patch = depth_m[v0:v1, u0:u1]
    n = patch.size
    vals = patch[(patch >= cfg.min_depth_m) & (patch <= cfg.max_depth_m)]
    if n == 0 or vals.size < max(3, cfg.min_valid_fraction * n):
        return None
    vals = np.sort(vals.astype(np.float64))
    limit = np.maximum(cfg.gap_m, cfg.gap_rel * vals[:-1])
    cuts = (np.flatnonzero(np.diff(vals) > limit) + 1).tolist()
    need = max(3, cfg.min_surface_fraction * vals.size)
    for a, b in zip([0, *cuts], [*cuts, vals.size], strict=True):  # surfaces, nearest first
        if b - a >= need:
            s = vals[a:b]
            z = _median_sorted(s)
            spread = _median_sorted(np.sort(np.abs(s - z)))
            return DepthSample(z, spread, vals.size / n, n)
    return None


def deproject(intr: CameraIntrinsics, u: float, v: float, z_m: float) -> np.ndarray:
    """3D point (camera frame, metres) of pixel ``(u, v)`` at depth ``z_m``."""
    if intr.model == "none" or not any(intr.coeffs):
        x = (u - intr.ppx) / intr.fx
        y = (v - intr.ppy) / intr.fy
        return np.array([x * z_m, y * z_m, z_m], dtype=float)
    import pyrealsense2 as rs

    return np.array(rs.rs2_deproject_pixel_to_point(_rs_intrinsics(intr), [u, v], z_m))


def project(intr: CameraIntrinsics, p_camera_m: np.ndarray) -> np.ndarray:
    """Pixel ``(u, v)`` of a camera-frame point (inverse of :func:`deproject`)."""
    p = np.asarray(p_camera_m, dtype=float)
    if intr.model == "none" or not any(intr.coeffs):
        return np.array([intr.fx * p[0] / p[2] + intr.ppx, intr.fy * p[1] / p[2] + intr.ppy])
    import pyrealsense2 as rs

    return np.array(rs.rs2_project_point_to_pixel(_rs_intrinsics(intr), p.tolist()))


def _rs_intrinsics(intr: CameraIntrinsics):  # -> pyrealsense2.intrinsics
    import pyrealsense2 as rs

    i = rs.intrinsics()
    i.width, i.height = intr.width, intr.height
    i.fx, i.fy, i.ppx, i.ppy = intr.fx, intr.fy, intr.ppx, intr.ppy
    try:
        i.model = getattr(rs.distortion, intr.model)
    except AttributeError:
        raise ValueError(f"unknown distortion model {intr.model!r}") from None
    i.coeffs = list(intr.coeffs)
    return i
