"""The hand-eye solve on synthetic data with known truth, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.board import BoardSpec
from calibration.camera import project
from calibration.geometry import (
    inv,
    make_T,
    perturb,
    pose_to_T,
    rotvec_to_matrix,
    transform_error,
)
from calibration.poses import SafeBox, generate_poses
from calibration.solver import (
    METHODS,
    CalibrationError,
    Observation,
    SolveOptions,
    _Chain,
    solve,
)
from sim_backends.charuco_render import eye_to_hand_scene


def test_eye_to_hand_20_poses_within_2mm_and_0_2deg(e2h_20):
    """Issue 5 acceptance: 0.3 px corner noise, 20 poses -> within 2 mm and 0.2 deg."""
    data = e2h_20
    assert len(data.observations) == 20
    sc = data.scene
    sol = solve(data.observations, "eye-to-hand", sc.board, sc.intrinsics)
    dt, dr = transform_error(sol.X, sc.T_base_camera)
    assert dt < 2.0 and dr < 0.2, (dt, dr)
    zt, zr = transform_error(sol.Z, sc.T_flange_board)
    assert zt < 2.0 and zr < 0.3
    # every method was tried and scored; the kept one has the smallest residual
    names = [c.name for c in sol.candidates]
    assert set(METHODS) <= set(names)
    ok = [c for c in sol.candidates if not c.error]
    assert sol.method == min(ok, key=lambda c: c.reproj_px).name
    assert sol.n_samples == 20 and not sol.rejected


def test_residuals_agree_with_the_true_error(e2h_20):
    """The reported residuals are what the true transform gives on the same data (they
    measure the noise, not a fit artefact), and the reported uncertainty of the transform is
    of the size of its true error."""
    data = e2h_20
    sc = data.scene
    sol = solve(data.observations, "eye-to-hand", sc.board, sc.intrinsics)
    ch = _Chain(data.observations, "eye-to-hand", sc.board, sc.intrinsics)
    true_res = ch.sample_residuals(sc.T_base_camera, sc.T_flange_board)
    t_true = np.sqrt(np.mean([r.translation_mm ** 2 for r in true_res]))
    r_true = np.sqrt(np.mean([r.rotation_deg ** 2 for r in true_res]))
    assert 0.7 < sol.translation_rms_mm / t_true < 1.1
    assert 0.7 < sol.rotation_rms_deg / r_true < 1.1
    # leave-one-out residuals (what verify sees on new poses) are close to the in-sample ones
    loo_t = np.sqrt(np.mean([r.translation_mm ** 2 for r in sol.loo]))
    assert sol.translation_rms_mm <= loo_t < 1.6 * sol.translation_rms_mm
    dt, dr = transform_error(sol.X, sc.T_base_camera)
    assert dt < 3.0 * sol.uncertainty_translation_mm
    assert dr < 3.0 * sol.uncertainty_rotation_deg


def _direct_observations(sc, n, seed, px_noise=0.3, robot_mm=0.2, robot_deg=0.02,
                         poses=None):
    """Observations without rendering: corners projected and jittered (fast; for statistics)."""
    from calibration.detect import BoardDetector

    rng = np.random.default_rng(seed)
    box = SafeBox(sc.safe_box_min_m, sc.safe_box_max_m)
    if poses is None:
        poses = [pose_to_T(p) for p in generate_poses(box, n, sc.aim_at_m, [0, 0, 1], seed=seed)]
    obj = sc.board.corner_points()
    det = BoardDetector(sc.board, sc.intrinsics)
    out = []
    for i, A in enumerate(poses, start=1):
        true = perturb(A, rng, robot_mm / 1000, robot_deg)
        T = sc.T_cam_board(true)
        px = project(sc.intrinsics, T, obj) + rng.normal(0, px_noise, (len(obj), 2))
        T_pnp, _ = det._pnp(obj, px)
        out.append(Observation(i, A, T_pnp, np.arange(len(obj)), px))
    return out


def test_uncertainty_is_calibrated_over_many_seeds():
    """Across 12 seeds the true errors and the jackknife estimates agree in size."""
    sc = eye_to_hand_scene()
    ratios_t, ratios_r = [], []
    for seed in range(12):
        obs = _direct_observations(sc, 20, seed)
        sol = solve(obs, "eye-to-hand", sc.board, sc.intrinsics)
        dt, dr = transform_error(sol.X, sc.T_base_camera)
        ratios_t.append(dt / sol.uncertainty_translation_mm)
        ratios_r.append(dr / sol.uncertainty_rotation_deg)
    # for a 3-D Gaussian error, |e| / sqrt(trace cov) has RMS 1
    rms_t = float(np.sqrt(np.mean(np.square(ratios_t))))
    rms_r = float(np.sqrt(np.mean(np.square(ratios_r))))
    assert 0.4 < rms_t < 1.6, ratios_t
    assert 0.4 < rms_r < 1.6, ratios_r
    assert max(ratios_t) < 3.5 and max(ratios_r) < 3.5


def test_eye_in_hand(eih_20):
    data = eih_20
    sc = data.scene
    assert len(data.observations) >= 18
    sol = solve(data.observations, "eye-in-hand", sc.board, sc.intrinsics)
    dt, dr = transform_error(sol.X, sc.T_flange_camera)
    assert dt < 2.0 and dr < 0.2, (dt, dr)
    zt, _ = transform_error(sol.Z, sc.T_base_board)
    assert zt < 2.0


def test_wrong_setup_does_not_give_a_transform(e2h_20):
    sc = e2h_20.scene
    with pytest.raises(CalibrationError, match="do not fit one eye-in-hand transform"):
        solve(e2h_20.observations, "eye-in-hand", sc.board, sc.intrinsics)


def test_outlier_is_rejected_by_id():
    sc = eye_to_hand_scene()
    obs = _direct_observations(sc, 20, seed=40)
    bad = obs[7]
    obs[7] = Observation(bad.id, bad.T_base_tcp @ make_T(rotvec_to_matrix([0.0, 0.03, 0.0]),
                                                          [0.02, 0.0, 0.0]),
                         bad.T_cam_board, bad.corner_ids, bad.ideal_px)
    sol = solve(obs, "eye-to-hand", sc.board, sc.intrinsics)
    assert list(sol.rejected) == [bad.id]
    assert "outlier" in sol.rejected[bad.id]
    dt, dr = transform_error(sol.X, sc.T_base_camera)
    assert dt < 2.0 and dr < 0.2
    # without rejection the same data gives a clearly worse transform
    sol2 = solve(obs, "eye-to-hand", sc.board, sc.intrinsics,
                 SolveOptions(reject_outliers=False, jackknife=False))
    assert transform_error(sol2.X, sc.T_base_camera)[0] > 2 * dt


def test_too_few_poses():
    sc = eye_to_hand_scene()
    obs = _direct_observations(sc, 4, seed=1)
    with pytest.raises(CalibrationError, match=r"too few samples: 4 usable.*at least 6"):
        solve(obs, "eye-to-hand", sc.board, sc.intrinsics)


def _one_planned_pose(sc) -> np.ndarray:
    """A pose from the scene's plan (seed 3): the base the degenerate pose sets vary about."""
    return pose_to_T(generate_poses(SafeBox(sc.safe_box_min_m, sc.safe_box_max_m), 1,
                                    sc.aim_at_m, [0, 0, 1], seed=3)[0])


def test_pure_translations_are_degenerate():
    sc = eye_to_hand_scene()
    base = _one_planned_pose(sc)
    rng = np.random.default_rng(2)
    poses = [make_T(base[:3, :3], base[:3, 3] + rng.uniform(-0.1, 0.1, 3)) for _ in range(15)]
    obs = _direct_observations(sc, 15, seed=2, poses=poses, robot_mm=0, robot_deg=0)
    with pytest.raises(CalibrationError, match=r"degenerate poses.*pure translations"):
        solve(obs, "eye-to-hand", sc.board, sc.intrinsics)


def test_rotations_about_one_axis_are_degenerate():
    sc = eye_to_hand_scene()
    base = _one_planned_pose(sc)
    rng = np.random.default_rng(3)
    poses = []
    for _ in range(15):
        R = base[:3, :3] @ rotvec_to_matrix([0.0, 0.0, rng.uniform(-0.5, 0.5)])
        poses.append(make_T(R, base[:3, 3] + rng.uniform(-0.1, 0.1, 3)))
    obs = _direct_observations(sc, 15, seed=3, poses=poses, robot_mm=0, robot_deg=0)
    with pytest.raises(CalibrationError, match=r"about \(nearly\) one axis"):
        solve(obs, "eye-to-hand", sc.board, sc.intrinsics)


def test_duplicate_ids_are_refused():
    sc = eye_to_hand_scene()
    obs = _direct_observations(sc, 8, seed=4)
    obs[3] = Observation(obs[2].id, obs[3].T_base_tcp, obs[3].T_cam_board, obs[3].corner_ids,
                         obs[3].ideal_px)
    with pytest.raises(CalibrationError, match=r"sample ids \[3\] appear more than once"):
        solve(obs, "eye-to-hand", sc.board, sc.intrinsics)


def test_options_are_checked():
    with pytest.raises(ValueError, match="unknown hand-eye method"):
        SolveOptions(methods=("tsai", "magic"))
    with pytest.raises(ValueError, match="min_samples must be >= 3"):
        SolveOptions(min_samples=2)


def test_single_method_without_refinement_still_works():
    sc = eye_to_hand_scene()
    obs = _direct_observations(sc, 20, seed=8, robot_mm=0.0, robot_deg=0.0, px_noise=0.1)
    sol = solve(obs, "eye-to-hand", sc.board, sc.intrinsics,
                SolveOptions(methods=("park",), refine=False))
    assert sol.method == "park"
    dt, dr = transform_error(sol.X, sc.T_base_camera)
    assert dt < 5.0 and dr < 0.3
    assert inv(sol.X).shape == (4, 4)
    assert BoardSpec().n_corners == 24
