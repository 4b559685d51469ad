"""How good is a camera-to-robot transform? Errors on poses the solve did not use.

``verify_session(result, session)`` takes the held-out samples of a session (``role =
"holdout"``, or every sample of a session recorded for verification), detects the board, and
compares the board pose the camera measures with the pose predicted through the robot and the
transform under test: ``T_cam_board = X^-1 G_i Z`` (see :mod:`calibration.solver`). The board
mount ``Z`` comes from the result file's ``extra`` (written by the solve); a result without it
(e.g. a hand-measured transform) gets ``Z`` fitted on the verification samples, which is said in
the report because it hides part of the error.

Per sample and as RMS/max: ``translation_mm`` (board centre), ``rotation_deg`` (board
orientation), ``reproj_px`` (corners). ``overlay_png`` draws, on each image, the detected
corners (green) and the corners and outline predicted through the robot (red).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.camera import distort_pixels, project
from calibration.detect import BoardDetector, Detection
from calibration.geometry import inv, pose_to_T
from calibration.offline import collect
from calibration.session import SessionData, read_image
from calibration.solver import CalibrationError, SampleResidual, _Chain
from drivers.perception.extrinsics import CameraExtrinsics


@dataclass
class VerifyReport:
    residuals: list[SampleResidual]
    excluded: dict[int, str]
    detections: dict[int, Detection]
    X: np.ndarray
    Z: np.ndarray
    z_fitted: bool = False
    warnings: list[str] = field(default_factory=list)

    def _rms(self, name: str) -> float:
        v = [getattr(r, name) for r in self.residuals]
        return float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")

    def _max(self, name: str) -> float:
        v = [getattr(r, name) for r in self.residuals]
        return float(np.max(v)) if v else float("nan")

    @property
    def translation_rms_mm(self) -> float:
        return self._rms("translation_mm")

    @property
    def rotation_rms_deg(self) -> float:
        return self._rms("rotation_deg")

    @property
    def reproj_rms_px(self) -> float:
        return self._rms("reproj_px")

    def to_dict(self) -> dict:
        return {
            "n_samples": len(self.residuals),
            "translation_rms_mm": self.translation_rms_mm,
            "rotation_rms_deg": self.rotation_rms_deg,
            "reproj_rms_px": self.reproj_rms_px,
            "translation_max_mm": self._max("translation_mm"),
            "rotation_max_deg": self._max("rotation_deg"),
            "z_fitted": self.z_fitted,
            "samples": [r.to_dict() for r in self.residuals],
            "excluded": {str(k): v for k, v in self.excluded.items()},
            "warnings": self.warnings,
        }

    def table(self) -> str:
        lines = ["  id  translation_mm  rotation_deg  reproj_px"]
        for r in self.residuals:
            lines.append(f"{r.id:>4}  {r.translation_mm:>14.2f}  {r.rotation_deg:>12.3f}  "
                         f"{r.reproj_px:>9.2f}")
        lines.append(f" RMS  {self.translation_rms_mm:>14.2f}  {self.rotation_rms_deg:>12.3f}  "
                     f"{self.reproj_rms_px:>9.2f}")
        lines.append(f" max  {self._max('translation_mm'):>14.2f}  "
                     f"{self._max('rotation_deg'):>12.3f}  {self._max('reproj_px'):>9.2f}")
        return "\n".join(lines)


def board_mount(result: CameraExtrinsics) -> np.ndarray | None:
    key = "T_tcp_board" if result.setup == "eye-to-hand" else "T_base_board"
    Z = result.extra.get(key)
    if Z is None:
        return None
    Z = np.asarray(Z, dtype=float)
    if Z.shape != (4, 4) or not np.all(np.isfinite(Z)):
        raise CalibrationError(f"result extra.{key}: expected a 4x4 matrix")
    return Z


def verify_session(result: CameraExtrinsics, data: SessionData,
                   roles: tuple[str, ...] = ("holdout",)) -> VerifyReport:
    """Errors of ``result`` on the session's samples with a role in ``roles``."""
    if result.setup != data.setup:
        raise CalibrationError(f"the result is for {result.setup}, the session {data.path} "
                               f"was recorded {data.setup}")
    warnings = []
    if result.serial and data.serial and result.serial != data.serial:
        raise CalibrationError(f"the result is for camera {result.serial}, the session "
                               f"{data.path} was recorded with camera {data.serial}")
    ri, si = result.intrinsics, data.intrinsics
    if (ri.width, ri.height) != (si.width, si.height) or abs(ri.fx - si.fx) > 0.5:
        warnings.append(f"the result's intrinsics ({ri.width}x{ri.height}, fx {ri.fx:.1f}) "
                        f"differ from the session's ({si.width}x{si.height}, fx {si.fx:.1f})")
    col = collect(data, roles, BoardDetector(data.board, data.intrinsics))
    if not col.observations:
        detail = "; ".join(f"{k}: {v}" for k, v in sorted(col.excluded.items())[:5])
        raise CalibrationError(
            f"{data.path}: no usable {'/'.join(roles)} sample to verify with"
            + (f" ({detail})" if detail else " (the session has none; record some with "
               "`hrc-cell calibrate verify` live, or use --all-samples)"))
    ch = _Chain(col.observations, data.setup, data.board, data.intrinsics)
    X = result.T_base_camera
    Z = board_mount(result)
    fitted = Z is None
    if fitted:
        Z = ch.z_from_x(X)
        warnings.append("the result has no board mount (extra.T_tcp_board/T_base_board): it "
                        "was fitted on the verification samples, so a constant error is "
                        "partly hidden")
    return VerifyReport(ch.sample_residuals(X, Z), col.excluded, col.detections, X, Z, fitted,
                        warnings)


def _crop_to(img: np.ndarray, pts: list[np.ndarray], zoom: bool) -> np.ndarray:
    """The region around the board (4:3, 40 % margin), or the whole image."""
    h, w = img.shape[:2]
    if not zoom or not pts:
        return img
    p = np.concatenate(pts)
    p = p[np.all(np.isfinite(p), axis=1)]
    if not len(p):
        return img
    c = (p.min(axis=0) + p.max(axis=0)) / 2
    half_w = max((p[:, 0].max() - p[:, 0].min()) * 0.7, (p[:, 1].max() - p[:, 1].min())
                 * 0.7 * 4 / 3, 60.0)
    half_w = min(half_w, w / 2, h / 2 * 4 / 3)
    half_h = half_w * 3 / 4
    x0 = int(np.clip(c[0] - half_w, 0, w - 2 * half_w))
    y0 = int(np.clip(c[1] - half_h, 0, h - 2 * half_h))
    return img[y0:y0 + int(2 * half_h), x0:x0 + int(2 * half_w)]


def overlay_png(path: str | os.PathLike[str], data: SessionData, report: VerifyReport,
                max_images: int = 12, tile_width: int = 480, zoom: bool = True,
                zoom_factor: float = 3.0) -> Path:
    """Draw detected (green) and predicted (red) corners on the verification images and
    write them as one tiled PNG; ``zoom`` crops each image to the board."""
    by_id = {r.id: r for r in report.residuals}
    ids = [i for i in sorted(data.images) if i in by_id or i in report.excluded][:max_images]
    tiles = []
    corners = data.board.corner_points()
    sx, sy, L = data.board.squares_x, data.board.squares_y, data.board.square_length_m
    outline = np.array([[0, 0, 0], [sx * L, 0, 0], [sx * L, sy * L, 0], [0, sy * L, 0]])
    for sid in ids:
        img = read_image(data, data.images[sid])
        vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
        pts: list[np.ndarray] = []
        # the marks are drawn at the size they will have in the tile
        scale = tile_width / vis.shape[1] * (zoom_factor if zoom else 1.0)
        pose = data.poses.get(sid)
        det = report.detections.get(sid)
        if det is not None and det.n_corners:
            pts.append(det.corners_px)
            for p in det.corners_px:
                cv2.circle(vis, (int(round(p[0])), int(round(p[1]))), max(2, int(5 / scale)),
                           (0, 200, 0), max(1, int(1.5 / scale)))
        text = f"#{sid}"
        if pose is not None:
            A = pose_to_T(pose.tcp_pose)
            G = A if data.setup == "eye-to-hand" else inv(A)
            T_pred = inv(report.X) @ G @ report.Z
            pc = distort_pixels(data.intrinsics, project(data.intrinsics, T_pred, corners))
            po = distort_pixels(data.intrinsics, project(data.intrinsics, T_pred, outline))
            if np.all(np.isfinite(po)):
                pts.append(po)
                cv2.polylines(vis, [np.round(po).astype(np.int32)], True, (0, 0, 255),
                              max(1, int(1.5 / scale)))
            d = max(3, int(7 / scale))
            for p in pc:
                if np.all(np.isfinite(p)):
                    x, y = int(round(p[0])), int(round(p[1]))
                    cv2.line(vis, (x - d, y), (x + d, y), (0, 0, 255), max(1, int(1 / scale)))
                    cv2.line(vis, (x, y - d), (x, y + d), (0, 0, 255), max(1, int(1 / scale)))
        r = by_id.get(sid)
        if r is not None:
            text += f"  {r.translation_mm:.1f} mm  {r.rotation_deg:.2f} deg  {r.reproj_px:.1f} px"
        else:
            text += "  " + report.excluded.get(sid, "")[:60]
        vis = _crop_to(vis, pts, zoom)
        scale = tile_width / vis.shape[1]
        tile = cv2.resize(vis, (tile_width, int(round(vis.shape[0] * scale))),
                          interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST)
        cv2.rectangle(tile, (0, 0), (tile_width, 22), (0, 0, 0), -1)
        cv2.putText(tile, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
        tiles.append(tile)
    if not tiles:
        raise CalibrationError("nothing to draw: no verification image")
    cols = min(3, len(tiles))
    h = max(t.shape[0] for t in tiles)
    rows = []
    for i in range(0, len(tiles), cols):
        row = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in tiles[i:i + cols]]
        row += [np.zeros_like(row[0])] * (cols - len(row))
        rows.append(np.hstack(row))
    sheet = np.vstack(rows)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), sheet):
        raise CalibrationError(f"{path}: could not write the PNG")
    return path
