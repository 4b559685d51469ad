"""Board rendering, detection and PnP on synthetic images whose truth is known."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.board import BoardError, BoardSpec
from calibration.camera import (
    CameraModelError,
    distort_pixels,
    intrinsics_from_dict,
    undistort_pixels,
)
from calibration.detect import BoardDetector, detector_offset_px
from calibration.geometry import (
    T_to_pose,
    inv,
    look_rotation,
    make_T,
    pose_to_T,
    rotvec_to_matrix,
    transform_error,
)
from drivers.perception.extrinsics import CameraIntrinsics
from sim_backends.charuco_render import BoardRenderer, RenderNoise, default_intrinsics


def _facing_pose(distance_m: float, tilt_deg: tuple[float, float, float]) -> np.ndarray:
    """Board pose in the camera: its centre on the optical axis, facing the camera, tilted."""
    board = BoardSpec(7, 5, 0.045, 0.034)
    R = rotvec_to_matrix(np.radians(tilt_deg))
    return make_T(R, np.array([0.0, 0.0, distance_m]) - R @ board.center_m), board


def test_pose_round_trip_and_inverse():
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = np.r_[rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)]
        T = pose_to_T(p)
        assert np.allclose(pose_to_T(T_to_pose(T)), T, atol=1e-9)
        assert np.allclose(inv(T) @ T, np.eye(4), atol=1e-9)
    R = look_rotation([0, 0, -1], [1, 0, 0])
    assert np.allclose(R[:, 2], [0, 0, -1]) and np.allclose(R[:, 0], [1, 0, 0])


def test_board_spec_errors_name_the_field():
    with pytest.raises(BoardError, match=r"cfg.toml: board.marker_length_m: must be smaller"):
        BoardSpec.from_dict({"square_length_m": 0.03, "marker_length_m": 0.04}, "cfg.toml")
    with pytest.raises(BoardError, match=r"board.dictionary: unknown ArUco dictionary"):
        BoardSpec.from_dict({"dictionary": "DICT_9X9_1"}, "cfg.toml")
    with pytest.raises(BoardError, match=r"board.squres_x: unknown key"):
        BoardSpec.from_dict({"squres_x": 7}, "cfg.toml")
    with pytest.raises(BoardError, match=r"DICT_4X4_50 has 50 markers, the board needs 60"):
        BoardSpec(12, 10, 0.02, 0.015, "DICT_4X4_50")


@pytest.mark.parametrize("model", ["brown_conrady", "inverse_brown_conrady",
                                   "modified_brown_conrady"])
def test_distortion_models_invert(model):
    intr = CameraIntrinsics(1280, 720, 900.0, 905.0, 641.0, 359.0, model,
                            (0.12, -0.25, 0.001, -0.0015, 0.09))
    px = np.random.default_rng(1).uniform([0, 0], [1280, 720], (200, 2))
    back = distort_pixels(intr, undistort_pixels(intr, px))
    assert np.max(np.abs(back - px)) < 1e-6
    ideal = undistort_pixels(intr, px)
    assert np.max(np.abs(ideal - px)) > 1.0  # the model does something


def test_unsupported_distortion_model_is_refused():
    intr = CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0, "kannala_brandt4",
                            (0.1, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(CameraModelError, match="kannala_brandt4"):
        undistort_pixels(intr, np.zeros((1, 2)))
    with pytest.raises(CameraModelError, match=r"s.json: camera.intrinsics.fx: expected a "):
        intrinsics_from_dict({"width": 640, "height": 480, "fx": "600"}, "s.json")


def test_detected_corners_sit_on_the_drawn_corners_without_bias():
    """The detector's known +0.5 px offset (OpenCV 4.10) is removed: corners agree with the
    drawn ones to a small fraction of a pixel and without a mean shift."""
    assert detector_offset_px() in (0.0, 0.5)
    intr = default_intrinsics()
    rng = np.random.default_rng(2)
    errs = []
    for tilt in [(0, 0, 0), (20, -10, 30), (-25, 15, -60), (10, 30, 95)]:
        T, board = _facing_pose(0.9, tilt)
        r = BoardRenderer(board, intr)
        img, drawn = r.render(T, rng, RenderNoise(blur_sigma_px=0.5, pixel_noise=1.0))
        d = BoardDetector(board, intr).detect(img)
        assert d.ok, d.reason
        assert d.n_corners == board.n_corners
        errs.append(d.ideal_px - drawn[d.corner_ids])
        dt, dr = transform_error(d.T_cam_board, T)
        assert dt < 2.0 and dr < 0.3
    e = np.concatenate(errs)
    assert np.all(np.abs(e.mean(axis=0)) < 0.05)
    assert np.sqrt(np.mean(e ** 2)) < 0.15


def test_corner_noise_is_in_the_image():
    """0.3 px corner noise moves the detected corners by about that much."""
    intr = default_intrinsics()
    T, board = _facing_pose(0.8, (10, 10, 0))
    r = BoardRenderer(board, intr)
    rng = np.random.default_rng(3)
    clean, clean_drawn = r.render(T, rng, RenderNoise())
    noisy, noisy_drawn = r.render(T, rng, RenderNoise(corner_noise_px=0.3))
    det = BoardDetector(board, intr)
    a, b = det.detect(clean), det.detect(noisy)
    assert a.ok and b.ok
    shift = b.ideal_px - a.ideal_px
    assert 0.2 < np.std(shift) < 0.45  # per axis
    # the detector follows the drawn (displaced) corners, not the ideal ones
    follow = np.sqrt(np.mean((b.ideal_px - noisy_drawn[b.corner_ids]) ** 2))
    ideal = np.sqrt(np.mean((b.ideal_px - clean_drawn[b.corner_ids]) ** 2))
    assert follow < 0.2 and ideal > 1.5 * follow, (follow, ideal)


def test_distorted_camera_gives_an_accurate_pose():
    intr = CameraIntrinsics(1280, 720, 910.0, 910.0, 645.0, 357.0, "brown_conrady",
                            (-0.30, 0.08, 0.001, 0.0005, 0.0))
    T, board = _facing_pose(0.7, (15, -20, 10))
    T = make_T(T[:3, :3], T[:3, 3] + [0.25, 0.08, 0.0])  # off-centre, where distortion bites
    img, _ = BoardRenderer(board, intr).render(T, np.random.default_rng(4))
    d = BoardDetector(board, intr).detect(img)
    assert d.ok, d.reason
    dt, dr = transform_error(d.T_cam_board, T)
    assert dt < 1.5 and dr < 0.3
    # the same image read as a pinhole camera is clearly worse
    pin = CameraIntrinsics(1280, 720, 910.0, 910.0, 645.0, 357.0, "brown_conrady",
                           (0.0, 0.0, 0.0, 0.0, 0.0))
    d2 = BoardDetector(board, pin).detect(img)
    assert d2.reproj_rms_px > 3 * d.reproj_rms_px
    assert transform_error(d2.T_cam_board, T)[0] > 10 * dt


def test_detection_failures_say_why():
    intr = default_intrinsics()
    board = BoardSpec(7, 5, 0.045, 0.034)
    det = BoardDetector(board, intr)
    blank = np.full((720, 1280), 120, np.uint8)
    assert det.detect(blank).reason == "no ArUco marker of the board found"
    small = np.full((480, 640), 120, np.uint8)
    assert "intrinsics are for 1280x720" in det.detect(small).reason
    # a board printed with another dictionary is not this board
    T, _ = _facing_pose(0.9, (0, 0, 0))
    other = BoardSpec(7, 5, 0.045, 0.034, "DICT_6X6_50")
    img, _ = BoardRenderer(other, intr).render(T, np.random.default_rng(5))
    assert not det.detect(img).ok
    # mostly out of view: too few corners
    T2 = make_T(T[:3, :3], T[:3, 3] + [0.68, 0.0, 0.0])
    img2, _ = BoardRenderer(board, intr).render(T2, np.random.default_rng(6))
    d = det.detect(img2)
    assert not d.ok and ("corners found, need" in d.reason or "marker" in d.reason)
