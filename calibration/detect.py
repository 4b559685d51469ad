"""ChArUco board detection and the board pose by PnP.

``detect_board(image, board, intrinsics)`` finds the ArUco markers and the ChArUco corners
(OpenCV's ``CharucoDetector``), maps the corners to ideal pinhole pixels (see
:mod:`calibration.camera`), and solves the board pose with IPPE (the planar PnP that returns
both mirror-ambiguous solutions; the one with the smaller reprojection error wins), refined by
Levenberg-Marquardt. The result says why it failed when it did (no markers, too few corners,
corners on one line, reprojection error too large), so the session log tells the operator what
to fix.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.board import BoardSpec
from calibration.camera import project, undistort_pixels
from calibration.geometry import make_T, rotvec_to_matrix
from drivers.perception.extrinsics import CameraIntrinsics

MIN_CORNERS = 6
MAX_REPROJ_PX = 2.0

_OFFSET_CACHE: dict[str, float] = {}


def detector_offset_px() -> float:
    """The constant offset of ``CharucoDetector``'s corners, measured once on a drawn board.

    OpenCV up to at least 4.10 returns ChArUco corners shifted by +0.5 px in x and y against
    ``cornerSubPix``'s pixel-centre convention (opencv/opencv issue 25539, fixed upstream
    later). A 0.5 px shift acts like a wrong principal point and biases every pose, so it is
    measured here on a board drawn at known pixel positions and removed; with a fixed OpenCV
    the measurement gives 0 and nothing changes.
    """
    key = cv2.__version__
    if key not in _OFFSET_CACHE:
        d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        b = cv2.aruco.CharucoBoard((5, 4), 0.04, 0.03, d)
        n, pad = 60, 40
        img = b.generateImage((5 * n, 4 * n), marginSize=0, borderBits=1)
        img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
        img = cv2.GaussianBlur(img, (0, 0), 1.0)
        corners, ids, _, _ = cv2.aruco.CharucoDetector(b).detectBoard(img)
        if ids is None or len(ids) < 4:  # pragma: no cover - would mean a broken OpenCV
            raise RuntimeError("OpenCV's CharucoDetector failed on a drawn board")
        obj = b.getChessboardCorners()[ids.ravel()][:, :2]
        expected = pad - 0.5 + obj / 0.04 * n  # the edge between texels i-1 and i is i - 0.5
        off = float(np.mean(corners.reshape(-1, 2) - expected))
        _OFFSET_CACHE[key] = round(off * 2.0) / 2.0 if abs(off * 2 - round(off * 2)) < 0.1 \
            else off
    return _OFFSET_CACHE[key]


@dataclass
class Detection:
    """The board in one image. ``ok`` is False with a ``reason`` when no pose was found."""

    ok: bool
    reason: str = ""
    n_markers: int = 0
    corner_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    corners_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # image pixels
    ideal_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # undistorted
    T_cam_board: np.ndarray | None = None
    reproj_rms_px: float = float("nan")

    @property
    def n_corners(self) -> int:
        return int(len(self.corner_ids))

    def summary(self) -> str:
        if not self.ok:
            return f"no board pose: {self.reason}"
        return (f"{self.n_corners} corners, {self.n_markers} markers, "
                f"reprojection {self.reproj_rms_px:.2f} px")


class BoardDetector:
    """Reusable detector for one board and camera (builds the OpenCV objects once)."""

    def __init__(self, board: BoardSpec, intrinsics: CameraIntrinsics,
                 min_corners: int = MIN_CORNERS, max_reproj_px: float = MAX_REPROJ_PX) -> None:
        self.board = board
        self.intrinsics = intrinsics
        self.min_corners = max(4, int(min_corners))
        self.max_reproj_px = float(max_reproj_px)
        self._cv_board = board.cv_board()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        cparams = cv2.aruco.CharucoParameters()
        self._detector = cv2.aruco.CharucoDetector(self._cv_board, cparams, params)
        self._obj = board.corner_points()
        self._K = intrinsics.camera_matrix()

    def detect(self, image: np.ndarray) -> Detection:
        if image is None or image.ndim not in (2, 3) or image.size == 0:
            return Detection(False, "not an image")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if gray.dtype != np.uint8:
            return Detection(False, f"expected an 8-bit image, got {gray.dtype}")
        h, w = gray.shape
        intr = self.intrinsics
        if (w, h) != (intr.width, intr.height):
            return Detection(False, f"image is {w}x{h}, the intrinsics are for "
                                    f"{intr.width}x{intr.height}")
        ch_corners, ch_ids, _m_corners, m_ids = self._detector.detectBoard(gray)
        n_markers = 0 if m_ids is None else len(m_ids)
        if n_markers == 0:
            return Detection(False, "no ArUco marker of the board found")
        if ch_ids is None or len(ch_ids) < self.min_corners:
            n = 0 if ch_ids is None else len(ch_ids)
            return Detection(False, f"{n} ChArUco corners found, need {self.min_corners}",
                             n_markers=n_markers)
        ids = ch_ids.reshape(-1).astype(int)
        px = ch_corners.reshape(-1, 2).astype(float) - detector_offset_px()
        if cv2.aruco.testCharucoCornersCollinear(self._cv_board, ch_ids):
            return Detection(False, "the corners found lie on one line", n_markers=n_markers,
                             corner_ids=ids, corners_px=px)
        ideal = undistort_pixels(intr, px)
        T, rms = self._pnp(self._obj[ids], ideal)
        det = Detection(True, "", n_markers, ids, px, ideal, T, rms)
        if not np.isfinite(rms) or rms > self.max_reproj_px:
            det.ok = False
            det.reason = (f"reprojection error {rms:.2f} px > {self.max_reproj_px} px "
                          "(motion blur, a bent board, or wrong board dimensions)")
        return det

    def _pnp(self, obj: np.ndarray, ideal: np.ndarray) -> tuple[np.ndarray | None, float]:
        zero = np.zeros(5)
        obj32 = obj.astype(np.float64)
        img = ideal.astype(np.float64)
        n, rvecs, tvecs, _errs = cv2.solvePnPGeneric(obj32, img, self._K, zero,
                                                     flags=cv2.SOLVEPNP_IPPE)
        best: tuple[np.ndarray | None, float] = (None, float("inf"))
        for i in range(n):
            rvec, tvec = cv2.solvePnPRefineLM(obj32, img, self._K, zero,
                                              rvecs[i].copy(), tvecs[i].copy())
            T = make_T(rotvec_to_matrix(rvec.ravel()), tvec.ravel())
            if T[2, 3] <= 0:
                continue
            err = project(self.intrinsics, T, obj) - ideal
            rms = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
            if rms < best[1]:
                best = (T, rms)
        return best


def detect_board(image: np.ndarray, board: BoardSpec, intrinsics: CameraIntrinsics) -> Detection:
    """One-off detection (builds a :class:`BoardDetector`; reuse one for many images)."""
    return BoardDetector(board, intrinsics).detect(image)
