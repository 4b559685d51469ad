"""Benchmark of the camera-to-robot calibration on synthetic data with known truth.

Eye-to-hand scene of :mod:`sim_backends.charuco_render` (1280x720 camera ~1 m from a
315 x 225 mm ChArUco board on the flange), 20 generated poses, 0.3 px corner noise drawn into
the images, 0.7 px blur, 2 grey levels of sensor noise, robot pose noise 0.2 mm / 0.02 deg per
axis. For each seed: render, detect, solve (all OpenCV hand-eye methods + joint refinement +
outlier check + jackknife). Prints one JSON object as the last line:

- ``translation_error_mm`` / ``rotation_error_deg``: error of T_base_camera against the truth
  (seed 0), with ``_mean`` / ``_max`` over all seeds;
- ``solve_s``: the solve for 20 poses (seed 0; ``solve_s_mean`` over seeds), detection
  excluded; ``detect_s_per_image``, ``render_s_per_image``;
- ``residual_translation_mm`` / ``residual_rotation_deg`` (what the result file reports),
  ``uncertainty_translation_mm`` / ``uncertainty_rotation_deg`` (the jackknife estimate of
  the error), ``closed_form_best_error_mm`` (the best closed-form method alone).

    .venv/bin/python bench/calibration.py [--seeds 5] [--poses 20] [--smoke]

``--smoke`` (tests/bench: the code path, not the figures): 1 seed, 8 poses.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.detect import BoardDetector  # noqa: E402
from calibration.geometry import perturb, pose_to_T, transform_error  # noqa: E402
from calibration.poses import SafeBox, generate_poses  # noqa: E402
from calibration.solver import Observation, solve  # noqa: E402
from sim_backends.charuco_render import BoardRenderer, RenderNoise, eye_to_hand_scene  # noqa: E402

SMOKE_KEYS = ("translation_error_mm", "rotation_error_deg", "solve_s",
              "translation_error_mm_max", "rotation_error_deg_max", "detect_s_per_image",
              "render_s_per_image", "uncertainty_translation_mm_mean",
              "closed_form_best_error_mm_mean")


def run(seed: int, n_poses: int = 20) -> dict:
    sc = eye_to_hand_scene()
    box = SafeBox(sc.safe_box_min_m, sc.safe_box_max_m)
    poses = generate_poses(box, n_poses, sc.aim_at_m, [0.0, 0.0, 1.0], seed=seed)
    rng = np.random.default_rng(10_000 + seed)
    renderer = BoardRenderer(sc.board, sc.intrinsics)
    det = BoardDetector(sc.board, sc.intrinsics)
    noise = RenderNoise(0.3, 0.7, 2.0, (0.85, 1.0))
    obs = []
    t_render = t_detect = 0.0
    for i, p in enumerate(poses, start=1):
        A = pose_to_T(p)
        true = perturb(A, rng, 0.0002, 0.02)
        t0 = time.perf_counter()
        img, _ = renderer.render(sc.T_cam_board(true), rng, noise)
        t1 = time.perf_counter()
        d = det.detect(img)
        t2 = time.perf_counter()
        t_render += t1 - t0
        t_detect += t2 - t1
        if d.ok:
            obs.append(Observation(i, A, d.T_cam_board, d.corner_ids, d.ideal_px))
    t0 = time.perf_counter()
    sol = solve(obs, "eye-to-hand", sc.board, sc.intrinsics)
    solve_s = time.perf_counter() - t0
    dt, dr = transform_error(sol.X, sc.T_base_camera)
    closed = [c for c in sol.candidates if not c.error and "+" not in c.name]
    best_closed = min(closed, key=lambda c: c.reproj_px)
    return {
        "translation_error_mm": dt, "rotation_error_deg": dr, "solve_s": solve_s,
        "n_detected": len(obs), "method": sol.method,
        "render_s_per_image": t_render / len(poses), "detect_s_per_image": t_detect / len(poses),
        "residual_translation_mm": sol.translation_rms_mm,
        "residual_rotation_deg": sol.rotation_rms_deg,
        "uncertainty_translation_mm": sol.uncertainty_translation_mm,
        "uncertainty_rotation_deg": sol.uncertainty_rotation_deg,
        "closed_form_best": best_closed.name,
        "closed_form_best_error_mm": transform_error(best_closed.X, sc.T_base_camera)[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--smoke", action="store_true", help="1 seed, 8 poses")
    args = ap.parse_args()
    if args.smoke:
        args.seeds, args.poses = 1, 8
    runs = []
    for s in range(args.seeds):
        r = run(s, args.poses)
        runs.append(r)
        print(f"seed {s}: {r['translation_error_mm']:.2f} mm {r['rotation_error_deg']:.3f} deg "
              f"({r['method']}, {r['n_detected']} detected), solve {r['solve_s']:.2f} s, "
              f"jackknife {r['uncertainty_translation_mm']:.2f} mm "
              f"{r['uncertainty_rotation_deg']:.3f} deg; best closed form "
              f"{r['closed_form_best']} {r['closed_form_best_error_mm']:.2f} mm")
    first = runs[0]
    out = {
        "poses": args.poses, "corner_noise_px": 0.3, "robot_pose_noise_mm": 0.2,
        "robot_pose_noise_deg": 0.02, "seeds": args.seeds,
        "translation_error_mm": round(first["translation_error_mm"], 3),
        "rotation_error_deg": round(first["rotation_error_deg"], 4),
        "solve_s": round(first["solve_s"], 3),
        "translation_error_mm_mean": round(float(np.mean([r["translation_error_mm"]
                                                          for r in runs])), 3),
        "translation_error_mm_max": round(max(r["translation_error_mm"] for r in runs), 3),
        "rotation_error_deg_mean": round(float(np.mean([r["rotation_error_deg"]
                                                        for r in runs])), 4),
        "rotation_error_deg_max": round(max(r["rotation_error_deg"] for r in runs), 4),
        "solve_s_mean": round(float(np.mean([r["solve_s"] for r in runs])), 3),
        "detect_s_per_image": round(float(np.mean([r["detect_s_per_image"] for r in runs])), 4),
        "render_s_per_image": round(float(np.mean([r["render_s_per_image"] for r in runs])), 4),
        "residual_translation_mm_mean": round(float(np.mean([r["residual_translation_mm"]
                                                             for r in runs])), 3),
        "residual_rotation_deg_mean": round(float(np.mean([r["residual_rotation_deg"]
                                                           for r in runs])), 4),
        "uncertainty_translation_mm_mean": round(float(np.mean(
            [r["uncertainty_translation_mm"] for r in runs])), 3),
        "uncertainty_rotation_deg_mean": round(float(np.mean(
            [r["uncertainty_rotation_deg"] for r in runs])), 4),
        "closed_form_best_error_mm_mean": round(float(np.mean(
            [r["closed_form_best_error_mm"] for r in runs])), 3),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
