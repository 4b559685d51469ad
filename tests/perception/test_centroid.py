"""Torso centre from landmarks + depth (unit tests: hand-made landmarks, no pose model)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.perception.centroid import TorsoConfig, measure_torso
from drivers.perception.depth import deproject
from drivers.perception.extrinsics import CameraIntrinsics
from drivers.perception.pose import (
    LEFT_HIP,
    LEFT_SHOULDER,
    N_LANDMARKS,
    RIGHT_HIP,
    RIGHT_SHOULDER,
    Pose2D,
)

INTR = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)
CFG = TorsoConfig()
PX = {RIGHT_SHOULDER: (130.0, 100.0), LEFT_SHOULDER: (190.0, 100.0),
      RIGHT_HIP: (140.0, 170.0), LEFT_HIP: (180.0, 170.0)}  # fmt: skip


def _pose(vis: dict[int, float] | None = None, px: dict[int, tuple] | None = None) -> Pose2D:
    xy = np.zeros((N_LANDMARKS, 2))
    v = np.zeros(N_LANDMARKS)
    for i, p in {**PX, **(px or {})}.items():
        xy[i] = p
        v[i] = 0.95
    for i, val in (vis or {}).items():
        v[i] = val
    return Pose2D(xy, v, (320, 240))


def _depth(z: float = 2.0) -> np.ndarray:
    d = np.full((240, 320), 4.0, np.float32)  # wall
    d[60:240, 110:211] = z  # the person
    return d


def _joint(i: int, z: float = 2.0) -> np.ndarray:
    p = deproject(INTR, *PX[i], z)
    return p + CFG.surface_offset_m * p / np.linalg.norm(p)


def test_shoulders_and_hips() -> None:
    m = measure_torso(_pose(), _depth(), INTR, cfg=CFG)
    assert m.ok and m.method == "shoulders+hips"
    expect = np.mean([_joint(i) for i in PX], axis=0)
    assert np.allclose(m.centroid_camera_m, expect, atol=1e-6)
    assert m.confidence == pytest.approx(0.95)
    # the joints lie behind the surface the camera sees
    assert m.points_camera_m["left_shoulder"][2] > 2.0


def test_hips_not_visible_extrapolates_along_gravity() -> None:
    m = measure_torso(_pose({LEFT_HIP: 0.2, RIGHT_HIP: 0.3}), _depth(), INTR, cfg=CFG)
    assert m.ok and m.method == "shoulders"
    S = (_joint(LEFT_SHOULDER) + _joint(RIGHT_SHOULDER)) / 2
    assert np.allclose(m.centroid_camera_m, S + [0, CFG.torso_half_length_m, 0], atol=1e-6)
    assert "visibility" in m.rejected["left_hip"]
    assert m.confidence == pytest.approx(0.95 * CFG.extrapolation_confidence)
    # a tilted camera: "down" is the base's -z seen from the camera, not the image's down
    up = np.array([0.0, -np.cos(0.4), np.sin(0.4)])
    m2 = measure_torso(_pose({LEFT_HIP: 0.2, RIGHT_HIP: 0.3}), _depth(), INTR, up, CFG)
    assert np.allclose(m2.centroid_camera_m, S - CFG.torso_half_length_m * up, atol=1e-6)


def test_hips_on_an_occluder_in_front_are_rejected() -> None:
    d = _depth()
    d[150:240, 100:220] = 1.5  # a bench in front of the hips
    m = measure_torso(_pose(), d, INTR, cfg=CFG)
    assert m.ok and m.method == "shoulders"
    assert "off the torso" in m.rejected["left_hip"] and "off the torso" in m.rejected["right_hip"]
    assert m.centroid_camera_m[2] > 2.0


def test_hips_outside_the_image() -> None:
    m = measure_torso(_pose(px={LEFT_HIP: (180.0, 260.0), RIGHT_HIP: (140.0, 255.0)}),
                      _depth(), INTR, cfg=CFG)  # fmt: skip
    assert m.ok and m.method == "shoulders" and m.rejected["left_hip"] == "outside the image"


def test_depth_hole_at_one_shoulder_uses_the_other() -> None:
    d = _depth()
    d[85:116, 115:146] = 0.0  # no depth around the right shoulder
    m = measure_torso(_pose(), d, INTR, cfg=CFG)
    assert m.ok and m.method == "one_shoulder"
    assert m.rejected["right_shoulder"] == "no valid depth in the patch"
    S = (_joint(LEFT_SHOULDER) + _joint(RIGHT_SHOULDER)) / 2
    assert np.linalg.norm(m.centroid_camera_m - (S + [0, 0.25, 0])) < 0.01
    assert m.confidence < 0.95 * CFG.one_shoulder_confidence + 1e-9


def test_no_depth_on_the_person_gives_no_point() -> None:
    d = _depth()
    d[60:240, 110:211] = 0.0
    m = measure_torso(_pose(), d, INTR, cfg=CFG)
    assert not m.ok and m.centroid_camera_m is None and m.reason == "no depth at the shoulders"
    assert m.confidence == 0.0


def test_shoulders_not_in_view() -> None:
    m = measure_torso(_pose({LEFT_SHOULDER: 0.1, RIGHT_SHOULDER: 0.2}), _depth(), INTR, cfg=CFG)
    assert not m.ok and m.reason == "no shoulder in view"
    m = measure_torso(_pose(px={LEFT_SHOULDER: (400.0, 100.0), RIGHT_SHOULDER: (330.0, 100.0)}),
                      _depth(), INTR, cfg=CFG)  # fmt: skip
    assert not m.ok


def test_shoulder_on_the_wall_behind_is_rejected() -> None:
    # the left shoulder landmark falls just beyond the body outline, on the wall
    m = measure_torso(_pose(px={LEFT_SHOULDER: (225.0, 100.0)}), _depth(), INTR, cfg=CFG)
    assert m.ok and "off the torso" in m.rejected["left_shoulder"]
    assert m.method == "one_shoulder" and abs(m.centroid_camera_m[2] - 2.0) < 0.15


def test_hips_on_a_bench_just_in_front_are_rejected_by_the_midline_step() -> None:
    d = _depth()
    d[150:240, 100:220] = 1.75  # 0.25 m in front: within the depth tolerance, but a step
    m = measure_torso(_pose(), d, INTR, cfg=CFG)
    assert m.method == "shoulders"
    assert m.rejected["left_hip"].startswith("occluded: depth steps by -0.25 m")
    # a body bending towards the camera changes depth smoothly: the hips are kept
    d = _depth()
    rows = np.arange(240, dtype=np.float32)[:, None]
    d[60:240, 110:211] = (2.0 - 0.2 * np.clip((rows[60:240] - 100) / 70, 0, 1)).repeat(101, 1)
    m = measure_torso(_pose(), d, INTR, cfg=CFG)
    assert m.method == "shoulders+hips"


def test_implausibly_short_torso_is_not_used() -> None:
    # hips 30 px (0.2 m) below the shoulders: MediaPipe fitting a small body to an upper body
    m = measure_torso(_pose(px={LEFT_HIP: (180.0, 130.0), RIGHT_HIP: (140.0, 130.0)}),
                      _depth(), INTR, cfg=CFG)  # fmt: skip
    assert m.method == "shoulders" and "implausible torso" in m.rejected["left_hip"]
