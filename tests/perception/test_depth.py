"""Robust depth sampling and deprojection (deprojection checked against pyrealsense2 itself)."""

from __future__ import annotations

import numpy as np
import pyrealsense2 as rs
import pytest

from drivers.perception.depth import DepthSamplingConfig, deproject, project, sample_depth
from drivers.perception.extrinsics import CameraIntrinsics

CFG = DepthSamplingConfig(patch_radius_px=4)


def _img(z: float = 2.0, shape=(60, 80)) -> np.ndarray:
    return np.full(shape, z, np.float32)


def test_noise_and_outliers_are_rejected() -> None:
    rng = np.random.default_rng(1)
    d = _img(2.0) + rng.normal(0, 0.01, (60, 80)).astype(np.float32)
    d[28:33, 38:41] = 9.5  # flying pixels far behind (beyond max depth): dropped
    d[30, 42] = 0.05  # a speck too close: dropped
    s = sample_depth(d, 40, 30, CFG)
    assert s is not None and abs(s.z_m - 2.0) < 0.01
    assert s.spread_m < 0.02


def test_holes_never_become_zero_depth() -> None:
    d = _img(2.0)
    d[20:41, 30:51] = 0.0  # a hole larger than the patch
    assert sample_depth(d, 40, 30, CFG) is None
    # a mostly-empty patch (only 10 % valid) is not trusted either
    rng = np.random.default_rng(2)
    d = _img(2.0)
    d[rng.random(d.shape) < 0.9] = 0.0
    assert sample_depth(d, 40, 30, CFG) is None
    # but a few holes are fine, and do not drag the depth towards 0
    d = _img(2.0)
    d[rng.random(d.shape) < 0.3] = 0.0
    s = sample_depth(d, 40, 30, CFG)
    assert s is not None and s.z_m == pytest.approx(2.0) and s.valid_fraction < 0.9


def test_patch_on_an_edge_takes_the_nearer_surface() -> None:
    d = _img(4.0)
    d[:, :41] = 2.0  # the body on the left, the wall on the right; patch straddles the edge
    s = sample_depth(d, 41, 30, CFG)
    assert s is not None and s.z_m == pytest.approx(2.0)
    # a thin nearer object (less than 30 % of the patch) is not the surface
    d = _img(2.0)
    d[:, 40] = 1.0
    s = sample_depth(d, 40, 30, CFG)
    assert s is not None and s.z_m == pytest.approx(2.0)


def test_outside_the_image() -> None:
    assert sample_depth(_img(), -3, 10, CFG) is None
    assert sample_depth(_img(), 10, 60, CFG) is None
    s = sample_depth(_img(), 0, 0, CFG)  # a clipped patch at the corner still works
    assert s is not None and s.n_pixels == 25


@pytest.mark.parametrize(
    "model, coeffs",
    [
        ("brown_conrady", (0, 0, 0, 0, 0)),
        ("inverse_brown_conrady", (0, 0, 0, 0, 0)),
        ("brown_conrady", (0.12, -0.25, 0.001, -0.002, 0.1)),
        ("inverse_brown_conrady", (-0.05, 0.06, 0.0005, 0.0007, -0.02)),
    ],
)
def test_deproject_matches_librealsense(model: str, coeffs: tuple) -> None:
    intr = CameraIntrinsics(640, 480, 612.3, 611.8, 318.2, 242.7, model, coeffs)
    ri = rs.intrinsics()
    ri.width, ri.height, ri.fx, ri.fy, ri.ppx, ri.ppy = 640, 480, 612.3, 611.8, 318.2, 242.7
    ri.model = getattr(rs.distortion, model)
    ri.coeffs = list(coeffs)
    for u, v, z in [(10.0, 20.0, 1.5), (320.0, 240.0, 2.0), (600.5, 470.25, 3.3)]:
        p = deproject(intr, u, v, z)
        ref = rs.rs2_deproject_pixel_to_point(ri, [u, v], z)
        assert np.allclose(p, ref, atol=1e-5)
        assert p[2] == pytest.approx(z)
        assert np.allclose(project(intr, p), [u, v], atol=1e-2)
