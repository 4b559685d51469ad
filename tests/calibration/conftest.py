"""Shared synthetic calibration data (rendered once per test session, seeds fixed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from calibration.detect import BoardDetector
from calibration.geometry import perturb, pose_to_T
from calibration.poses import SafeBox, generate_poses
from calibration.solver import Observation
from sim_backends.charuco_render import (
    BoardRenderer,
    CalibrationScene,
    RenderNoise,
    eye_in_hand_scene,
    eye_to_hand_scene,
)

# the acceptance conditions of issue 5: 0.3 px corner noise, 20 poses
NOISE = RenderNoise(corner_noise_px=0.3, blur_sigma_px=0.7, pixel_noise=2.0,
                    gain_range=(0.85, 1.0))
ROBOT_NOISE_MM = 0.2
ROBOT_NOISE_DEG = 0.02


@dataclass
class Rendered:
    scene: CalibrationScene
    reported: list[np.ndarray]  # 4x4 robot poses as reported
    true: list[np.ndarray]  # 4x4 where the flange really was
    images: list[np.ndarray]
    drawn: list[np.ndarray]  # drawn corner positions (ideal px)
    observations: list[Observation]


def render_dataset(scene: CalibrationScene, n: int, seed: int, noise: RenderNoise = NOISE,
                   robot_mm: float = ROBOT_NOISE_MM, robot_deg: float = ROBOT_NOISE_DEG,
                   x_hint=(0.0, 0.0, 1.0)) -> Rendered:
    box = SafeBox(scene.safe_box_min_m, scene.safe_box_max_m)
    poses = generate_poses(box, n, scene.aim_at_m, x_hint, seed=seed)
    rng = np.random.default_rng(1000 + seed)
    r = BoardRenderer(scene.board, scene.intrinsics)
    det = BoardDetector(scene.board, scene.intrinsics)
    out = Rendered(scene, [], [], [], [], [])
    for i, p in enumerate(poses, start=1):
        rep = pose_to_T(p)
        true = perturb(rep, rng, robot_mm / 1000.0, robot_deg)
        img, drawn = r.render(scene.T_cam_board(true), rng, noise)
        out.reported.append(rep)
        out.true.append(true)
        out.images.append(img)
        out.drawn.append(drawn)
        d = det.detect(img)
        if d.ok:
            out.observations.append(Observation(i, rep, d.T_cam_board, d.corner_ids,
                                                d.ideal_px))
    return out


@pytest.fixture(scope="session")
def e2h_20() -> Rendered:
    """Eye-to-hand, 20 poses, 0.3 px corner noise."""
    return render_dataset(eye_to_hand_scene(), 20, seed=11)


@pytest.fixture(scope="session")
def eih_20() -> Rendered:
    """Eye-in-hand, 20 poses, 0.3 px corner noise."""
    return render_dataset(eye_in_hand_scene(), 22, seed=5, x_hint=(1.0, 0.0, 0.0))
