"""Solve a saved session: pair poses and images by id, detect, solve, write the result.

``solve_session(SESSION_DIR)`` is what ``hrc-cell calibrate solve SESSION_DIR`` runs, and what
``hrc-cell calibrate`` runs right after taking the samples: the live run and an offline re-solve
go through the same code on the same files. Every sample that cannot be used is listed with
the reason (an image without a pose, a pose without an image, no board in the image...), and
the solve refuses (:class:`calibration.solver.CalibrationError`) rather than produce a
transform from too little or degenerate data.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from calibration.detect import BoardDetector, Detection
from calibration.geometry import pose_to_T
from calibration.session import SessionData, SessionError, load_session, now_iso, read_image
from calibration.solver import CalibrationError, Observation, Solution, SolveOptions, solve
from drivers.durable import replace_file
from drivers.perception.extrinsics import (
    CalibrationResiduals,
    CameraExtrinsics,
)

RESULT_NAME = "camera_to_robot.json"


@dataclass
class Collected:
    observations: list[Observation]
    detections: dict[int, Detection]
    excluded: dict[int, str] = field(default_factory=dict)  # id -> why the sample is not used
    n_images: int = 0


def collect(data: SessionData, roles: Sequence[str] = ("calib",),
            detector: BoardDetector | None = None,
            progress: Callable[[str], None] | None = None) -> Collected:
    """Observations of the session's samples with a role in ``roles``, paired by id."""
    det = detector or BoardDetector(data.board, data.intrinsics)
    say = progress or (lambda _m: None)
    out = Collected([], {})
    ids = sorted(set(data.poses) | set(data.images))
    for sid in ids:
        pose = data.poses.get(sid)
        img_rec = data.images.get(sid)
        if pose is not None and pose.role not in roles:
            continue
        if img_rec is None:
            out.excluded[sid] = "robot pose without an image"
            continue
        out.n_images += 1
        if pose is None:
            out.excluded[sid] = f"image {img_rec.file} has no matching robot pose"
            continue
        try:
            img = read_image(data, img_rec)
        except SessionError as e:
            out.excluded[sid] = str(e)
            continue
        d = det.detect(img)
        out.detections[sid] = d
        if not d.ok:
            out.excluded[sid] = f"{img_rec.file}: {d.reason}"
            say(f"  sample {sid}: {d.summary()}")
            continue
        say(f"  sample {sid}: {d.summary()}")
        out.observations.append(Observation(sid, pose_to_T(pose.tcp_pose), d.T_cam_board,
                                            d.corner_ids, d.ideal_px))
    return out


def _no_board_message(data: SessionData, col: Collected) -> str:
    b = data.board
    reasons = sorted({r.split(": ", 1)[-1] for sid, r in col.excluded.items()
                      if sid in col.detections})
    return (f"the board was not detected in any of the {col.n_images} images of "
            f"{data.path} (expected a {b.squares_x}x{b.squares_y} ChArUco board, "
            f"{b.dictionary}, {b.square_length_m * 1000:.1f} mm squares): check that the "
            "board settings match the printed board, and that it is in view, in focus and "
            f"lit. Detector said: {'; '.join(reasons[:3]) or 'nothing'}")


@dataclass
class SolveReport:
    solution: Solution
    collected: Collected
    result_path: Path | None
    solution_path: Path
    extrinsics: CameraExtrinsics


def solve_session(path: str | os.PathLike[str], options: SolveOptions | None = None,
                  output: str | os.PathLike[str] | None = None,
                  include_holdout: bool = False,
                  progress: Callable[[str], None] | None = None) -> SolveReport:
    """Solve a saved session and write ``solutions/<time>.json`` and the result file
    (``output``, default ``SESSION_DIR/camera_to_robot.json``)."""
    say = progress or (lambda _m: None)
    data = load_session(path)
    for w in data.warnings:
        say(f"warning: {w}")
    roles = ("calib", "holdout") if include_holdout else ("calib",)
    say(f"detecting the board in {len(data.images)} images of {data.path} ...")
    col = collect(data, roles, progress=say)
    if col.n_images == 0:
        raise CalibrationError(f"{data.path}: the session has no images to solve from")
    if col.detections and not any(d.ok for d in col.detections.values()):
        raise CalibrationError(_no_board_message(data, col))
    for sid, why in sorted(col.excluded.items()):
        say(f"  not used: sample {sid}: {why}")
    try:
        sol = solve(col.observations, data.setup, data.board, data.intrinsics, options)
    except CalibrationError as e:
        if col.excluded:
            raise CalibrationError(f"{e} ({len(col.excluded)} sample(s) not usable: "
                                   + "; ".join(f"{k}: {v}" for k, v in
                                               sorted(col.excluded.items())[:5]) + ")") from None
        raise
    ext = to_extrinsics(sol, data, col)
    sol_dir = data.path / "solutions"
    sol_dir.mkdir(exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
    sol_path = sol_dir / f"{stamp}.json"
    doc = sol.to_dict()
    doc["created"] = now_iso()
    doc["excluded"] = {str(k): v for k, v in sorted(col.excluded.items())}
    replace_file(sol_path, json.dumps(_finite(doc), indent=1) + "\n")
    result_path = Path(output) if output is not None else data.path / RESULT_NAME
    ext.save(result_path)
    return SolveReport(sol, col, result_path, sol_path, ext)


def to_extrinsics(sol: Solution, data: SessionData, col: Collected | None = None
                  ) -> CameraExtrinsics:
    """The result-file object of a solution (``extra`` keeps what ``verify`` needs)."""
    z_key = "T_tcp_board" if sol.setup == "eye-to-hand" else "T_base_board"
    extra = {
        z_key: sol.Z.tolist(),
        "board": data.board.to_dict(),
        "session": str(data.path),
        "reproj_rms_px": sol.reproj_rms_px,
        "uncertainty": {"translation_mm": sol.uncertainty_translation_mm,
                        "rotation_deg": sol.uncertainty_rotation_deg,
                        "point_at_2m_mm": sol.uncertainty_point_2m_mm},
        "residuals_meaning": "RMS over samples of the board pose measured by the camera vs "
                             "predicted through the robot; uncertainty = jackknife estimate "
                             "of the error of T_base_camera",
        "used_ids": sol.used_ids,
        "rejected": {str(k): v for k, v in sol.rejected.items()},
        "methods": {c.name: (c.error or round(c.reproj_px, 4)) for c in sol.candidates},
    }
    if sol.setup == "eye-in-hand":
        extra["T_base_camera_is"] = "T_tcp_camera (camera relative to the TCP)"
    return CameraExtrinsics(
        T_base_camera=sol.X, intrinsics=data.intrinsics, serial=data.serial, setup=sol.setup,
        method=f"charuco-hand-eye/{sol.method}",
        residuals=CalibrationResiduals(sol.translation_rms_mm, sol.rotation_rms_deg),
        n_samples=sol.n_samples, extra=_finite(extra))


def _finite(obj):
    """JSON has no NaN: replace non-finite floats by None."""
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj
