"""The hand-eye solve: robot poses + board poses -> the camera-to-robot transform.

Two set-ups, one equation. With ``A_i`` the robot's TCP pose (``T_base_tcp``) and ``B_i`` the
board pose the camera measured (``T_cam_board``) for sample ``i``:

- eye-to-hand (camera fixed, board on the flange): ``X = T_base_camera`` is wanted,
  ``Z = T_tcp_board`` is a by-product, and ``B_i = X^-1 A_i Z``;
- eye-in-hand (camera on the flange, board fixed): ``X = T_tcp_camera`` is wanted,
  ``Z = T_base_board``, and ``B_i = X^-1 A_i^-1 Z``.

Writing ``G_i = A_i`` or ``A_i^-1``, both read ``B_i = X^-1 G_i Z``. The solve:

1. checks the data: enough samples, rotations between poses large enough and about more than
   one axis (pure translations leave the problem undetermined: an error, never a transform);
2. runs every closed-form method OpenCV has (``calibrateHandEye`` with TSAI, PARK, HORAUD,
   ANDREFF, DANIILIDIS, ``calibrateRobotWorldHandEye`` with SHAH and LI), scores each by the
   reprojection error of all board corners through the chain ``X^-1 G_i Z``;
3. refines the best one by least squares on the same reprojection error (``X`` and ``Z``
   together, 12 parameters) and keeps it if it scores better;
4. rejects outlier samples one at a time (per-sample reprojection error far above the
   median) and solves again, up to a limit;
5. estimates how good the transform is: leave-one-out (jackknife) re-solves give the spread of
   ``X`` (``uncertainty``, an estimate of its error) and each sample's error when it was not
   used (``loo``, what ``verify`` measures on new poses).

Residuals are reported per sample and as RMS: ``translation_mm`` is the distance between the
board centre as the camera measured it and as the robot chain predicts it, ``rotation_deg`` the
angle between the two board orientations, ``reproj_px`` the corner reprojection error.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares

from calibration.board import BoardSpec
from calibration.camera import project
from calibration.geometry import (
    inv,
    make_T,
    mean_transform,
    rotation_angle_deg,
    rotvec_to_matrix,
)
from drivers.perception.extrinsics import SETUPS, CameraIntrinsics

HARD_MIN_SAMPLES = 3
DEFAULT_MIN_SAMPLES = 6
MIN_ROTATION_DEG = 5.0  # largest rotation between two poses must exceed this
MIN_AXIS_SPREAD = 0.15  # second/first singular value of the rotation axes

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
METHODS = tuple(HAND_EYE_METHODS) + tuple(ROBOT_WORLD_METHODS)


class CalibrationError(RuntimeError):
    """The data cannot give a trustworthy transform; the message says why and what to do."""


@dataclass
class Observation:
    """One usable sample: the robot pose and the board seen in the image taken there."""

    id: int
    T_base_tcp: np.ndarray  # 4x4, as the robot reported it
    T_cam_board: np.ndarray  # 4x4, from PnP
    corner_ids: np.ndarray  # (M,) ChArUco corner ids
    ideal_px: np.ndarray  # (M, 2) undistorted corner pixels


@dataclass
class SolveOptions:
    methods: tuple[str, ...] = METHODS
    refine: bool = True
    min_samples: int = DEFAULT_MIN_SAMPLES
    reject_outliers: bool = True
    outlier_factor: float = 3.0  # x median per-sample reprojection error
    outlier_floor_px: float = 1.0  # never reject below this per-sample reprojection error
    max_outlier_fraction: float = 0.3
    max_reproj_rms_px: float = 10.0  # above this the data does not fit the model at all
    jackknife: bool = True

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ValueError(f"unknown hand-eye method(s) {unknown}; known: {', '.join(METHODS)}")
        if self.min_samples < HARD_MIN_SAMPLES:
            raise ValueError(f"min_samples must be >= {HARD_MIN_SAMPLES}, got {self.min_samples}")


@dataclass
class SampleResidual:
    id: int
    reproj_px: float
    translation_mm: float
    rotation_deg: float

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "reproj_px": self.reproj_px,
                "translation_mm": self.translation_mm, "rotation_deg": self.rotation_deg}


@dataclass
class MethodResult:
    name: str
    X: np.ndarray | None
    Z: np.ndarray | None
    reproj_px: float = float("inf")
    translation_mm: float = float("inf")
    rotation_deg: float = float("inf")
    error: str = ""

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name}
        if self.error:
            d["error"] = self.error
        else:
            d.update(reproj_px=self.reproj_px, translation_mm=self.translation_mm,
                     rotation_deg=self.rotation_deg, X=self.X.tolist())
        return d


@dataclass
class Solution:
    setup: str
    X: np.ndarray  # T_base_camera (eye-to-hand) or T_tcp_camera (eye-in-hand)
    Z: np.ndarray  # T_tcp_board (eye-to-hand) or T_base_board (eye-in-hand)
    method: str
    residuals: list[SampleResidual]
    candidates: list[MethodResult]
    used_ids: list[int]
    rejected: dict[int, str] = field(default_factory=dict)
    uncertainty_translation_mm: float = float("nan")
    uncertainty_rotation_deg: float = float("nan")
    uncertainty_point_2m_mm: float = float("nan")  # a point 2 m in front of the camera
    loo: list[SampleResidual] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    solve_s: float = 0.0

    @staticmethod
    def _rms(vals: Sequence[float]) -> float:
        return float(np.sqrt(np.mean(np.square(vals)))) if len(vals) else float("nan")

    @property
    def translation_rms_mm(self) -> float:
        return self._rms([r.translation_mm for r in self.residuals])

    @property
    def rotation_rms_deg(self) -> float:
        return self._rms([r.rotation_deg for r in self.residuals])

    @property
    def reproj_rms_px(self) -> float:
        return self._rms([r.reproj_px for r in self.residuals])

    @property
    def n_samples(self) -> int:
        return len(self.used_ids)

    def to_dict(self) -> dict[str, Any]:
        return {
            "setup": self.setup,
            "X": self.X.tolist(),
            "Z": self.Z.tolist(),
            "X_is": "T_base_camera" if self.setup == "eye-to-hand" else "T_tcp_camera",
            "Z_is": "T_tcp_board" if self.setup == "eye-to-hand" else "T_base_board",
            "method": self.method,
            "n_samples": self.n_samples,
            "used_ids": self.used_ids,
            "rejected": {str(k): v for k, v in self.rejected.items()},
            "residuals_rms": {"translation_mm": self.translation_rms_mm,
                              "rotation_deg": self.rotation_rms_deg,
                              "reproj_px": self.reproj_rms_px},
            "uncertainty": {"translation_mm": self.uncertainty_translation_mm,
                            "rotation_deg": self.uncertainty_rotation_deg,
                            "point_at_2m_mm": self.uncertainty_point_2m_mm},
            "leave_one_out_rms": {
                "translation_mm": self._rms([r.translation_mm for r in self.loo]),
                "rotation_deg": self._rms([r.rotation_deg for r in self.loo]),
                "reproj_px": self._rms([r.reproj_px for r in self.loo]),
            },
            "residuals": [r.to_dict() for r in self.residuals],
            "leave_one_out": [r.to_dict() for r in self.loo],
            "candidates": [c.to_dict() for c in self.candidates],
            "warnings": self.warnings,
            "solve_s": self.solve_s,
        }


# --------------------------------------------------------------------------- the chain


class _Chain:
    """Vectorised ``B_i = X^-1 G_i Z`` and the corner projection through it."""

    def __init__(self, obs: Sequence[Observation], setup: str, board: BoardSpec,
                 intr: CameraIntrinsics) -> None:
        self.obs = list(obs)
        self.setup = setup
        self.intr = intr
        self.G = np.stack([o.T_base_tcp if setup == "eye-to-hand" else inv(o.T_base_tcp)
                           for o in self.obs])
        self.B = np.stack([o.T_cam_board for o in self.obs])
        obj = board.corner_points()
        self.center = board.center_m
        self.obj = [obj[o.corner_ids] for o in self.obs]
        self.img = [o.ideal_px for o in self.obs]
        self.n_pts = np.array([len(o.corner_ids) for o in self.obs])
        # stacked corners for the vectorised projection
        self.obj_all = np.concatenate(self.obj)
        self.img_all = np.concatenate(self.img)
        self.owner = np.repeat(np.arange(len(self.obs)), self.n_pts)

    def predicted(self, X: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """(N, 4, 4) board poses in the camera predicted by the chain."""
        return inv(X)[None] @ self.G @ Z[None]

    def reproj_residuals(self, X: np.ndarray, Z: np.ndarray) -> np.ndarray:
        P = self.predicted(X, Z)[self.owner]  # (M, 4, 4)
        pc = np.einsum("mij,mj->mi", P[:, :3, :3], self.obj_all) + P[:, :3, 3]
        z = np.maximum(pc[:, 2], 1e-6)
        u = self.intr.fx * pc[:, 0] / z + self.intr.ppx
        v = self.intr.fy * pc[:, 1] / z + self.intr.ppy
        return np.concatenate([u - self.img_all[:, 0], v - self.img_all[:, 1]])

    def sample_residuals(self, X: np.ndarray, Z: np.ndarray) -> list[SampleResidual]:
        P = self.predicted(X, Z)
        out = []
        for i, o in enumerate(self.obs):
            err = project(self.intr, P[i], self.obj[i]) - self.img[i]
            rp = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
            c_meas = self.B[i, :3, :3] @ self.center + self.B[i, :3, 3]
            c_pred = P[i, :3, :3] @ self.center + P[i, :3, 3]
            dt = float(np.linalg.norm(c_meas - c_pred)) * 1000.0
            dr = rotation_angle_deg(self.B[i, :3, :3].T @ P[i, :3, :3])
            out.append(SampleResidual(o.id, rp, dt, dr))
        return out

    def z_from_x(self, X: np.ndarray) -> np.ndarray:
        """Least-squares-ish Z for a given X: the mean of ``G_i^-1 X B_i``."""
        return mean_transform([inv(G) @ X @ B for G, B in zip(self.G, self.B, strict=True)])

    def subset(self, keep: Sequence[int]) -> _Chain:
        """The chain restricted to the observations at positions ``keep``."""
        keep = list(keep)
        new = _Chain.__new__(_Chain)
        new.obs = [self.obs[i] for i in keep]
        new.setup, new.intr, new.center = self.setup, self.intr, self.center
        new.G, new.B = self.G[keep], self.B[keep]
        new.obj = [self.obj[i] for i in keep]
        new.img = [self.img[i] for i in keep]
        new.n_pts = self.n_pts[keep]
        new.obj_all = np.concatenate(new.obj)
        new.img_all = np.concatenate(new.img)
        new.owner = np.repeat(np.arange(len(new.obs)), new.n_pts)
        return new


# --------------------------------------------------------------------------- checks


def check_motion(T_base_tcp: Sequence[np.ndarray]) -> tuple[float, float]:
    """(largest rotation between two poses in degrees, spread of the rotation axes in [0, 1]).

    The spread is the second singular value over the first of the stacked rotation axes of
    all relative motions (weighted by sin of their angle): 0 when every rotation is about
    one axis."""
    Rs = [T[:3, :3] for T in T_base_tcp]
    max_deg = 0.0
    axes = []
    for i in range(len(Rs)):
        for j in range(i + 1, len(Rs)):
            Rij = Rs[i].T @ Rs[j]
            ang = rotation_angle_deg(Rij)
            max_deg = max(max_deg, ang)
            if ang > 1.0:
                w = np.array([Rij[2, 1] - Rij[1, 2], Rij[0, 2] - Rij[2, 0],
                              Rij[1, 0] - Rij[0, 1]]) / 2.0  # sin(angle) * axis
                axes.append(w)
    if len(axes) < 2:
        return max_deg, 0.0
    s = np.linalg.svd(np.array(axes), compute_uv=False)
    return max_deg, float(s[1] / s[0]) if s[0] > 0 else 0.0


def _check(obs: Sequence[Observation], opts: SolveOptions) -> None:
    n = len(obs)
    if n < opts.min_samples:
        raise CalibrationError(
            f"too few samples: {n} usable (board detected and robot pose known), need at "
            f"least {opts.min_samples}; take more poses (15-25 is typical)")
    max_deg, spread = check_motion([o.T_base_tcp for o in obs])
    if max_deg < MIN_ROTATION_DEG:
        raise CalibrationError(
            f"degenerate poses: the robot orientations differ by at most {max_deg:.1f} deg "
            "(pure translations); the hand-eye problem needs rotations of 15-30 deg about at "
            "least two different axes between poses")
    if spread < MIN_AXIS_SPREAD:
        raise CalibrationError(
            f"degenerate poses: all rotations between poses are about (nearly) one axis "
            f"(axis spread {spread:.2f} < {MIN_AXIS_SPREAD}); tilt the flange about two "
            "different axes as well")


# --------------------------------------------------------------------------- methods


def _closed_form(ch: _Chain, name: str) -> MethodResult:
    Gi = [inv(G) for G in ch.G]
    try:
        if name in HAND_EYE_METHODS:
            R, t = cv2.calibrateHandEye(
                [g[:3, :3] for g in Gi], [g[:3, 3] for g in Gi],
                [b[:3, :3] for b in ch.B], [b[:3, 3] for b in ch.B],
                method=HAND_EYE_METHODS[name])
            X = make_T(R, t.ravel())
            Z = ch.z_from_x(X)
        else:
            R_zi, t_zi, R_xi, t_xi = cv2.calibrateRobotWorldHandEye(
                [b[:3, :3] for b in ch.B], [b[:3, 3] for b in ch.B],
                [g[:3, :3] for g in ch.G], [g[:3, 3] for g in ch.G],
                method=ROBOT_WORLD_METHODS[name])
            X = inv(make_T(R_xi, t_xi.ravel()))
            Z = inv(make_T(R_zi, t_zi.ravel()))
    except cv2.error as e:
        return MethodResult(name, None, None, error=f"OpenCV failed: {e.msg or e}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Z))):
        return MethodResult(name, None, None, error="no finite solution")
    return _score(ch, name, X, Z)


def _score(ch: _Chain, name: str, X: np.ndarray, Z: np.ndarray) -> MethodResult:
    res = ch.sample_residuals(X, Z)
    return MethodResult(
        name, X, Z,
        reproj_px=Solution._rms([r.reproj_px for r in res]),
        translation_mm=Solution._rms([r.translation_mm for r in res]),
        rotation_deg=Solution._rms([r.rotation_deg for r in res]))


def _refine(ch: _Chain, X0: np.ndarray, Z0: np.ndarray, loss: str = "linear"
            ) -> tuple[np.ndarray, np.ndarray]:
    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = X0 @ make_T(rotvec_to_matrix(p[0:3]), p[3:6])
        Z = Z0 @ make_T(rotvec_to_matrix(p[6:9]), p[9:12])
        return X, Z

    def fun(p: np.ndarray) -> np.ndarray:
        return ch.reproj_residuals(*unpack(p))

    r = least_squares(fun, np.zeros(12), method="lm" if loss == "linear" else "trf",
                      loss=loss, f_scale=1.5, x_scale=np.r_[[1e-2] * 3, [1e-3] * 3,
                                                            [1e-2] * 3, [1e-3] * 3],
                      max_nfev=200)
    return unpack(r.x)


def _solve_once(ch: _Chain, opts: SolveOptions) -> tuple[MethodResult, list[MethodResult]]:
    cands = [_closed_form(ch, m) for m in opts.methods]
    ok = [c for c in cands if not c.error]
    if not ok:
        raise CalibrationError("every hand-eye method failed: "
                               + "; ".join(f"{c.name}: {c.error}" for c in cands))
    best = min(ok, key=lambda c: c.reproj_px)
    if opts.refine:
        X, Z = _refine(ch, best.X, best.Z)
        ref = _score(ch, f"{best.name}+refine", X, Z)
        cands.append(ref)
        if ref.reproj_px <= best.reproj_px:
            best = ref
    return best, cands


def solve(observations: Sequence[Observation], setup: str, board: BoardSpec,
          intrinsics: CameraIntrinsics, options: SolveOptions | None = None) -> Solution:
    """Solve the hand-eye problem for paired observations (see the module docstring)."""
    t0 = time.perf_counter()
    opts = options or SolveOptions()
    if setup not in SETUPS:
        raise CalibrationError(f"setup must be one of {', '.join(SETUPS)}, got {setup!r}")
    ids = [o.id for o in observations]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise CalibrationError(f"sample ids {dup} appear more than once; each sample pairs "
                               "one pose and one image by a unique id")
    _check(observations, opts)
    full = _Chain(observations, setup, board, intrinsics)
    keep = list(range(len(observations)))
    rejected: dict[int, str] = {}
    max_reject = int(np.floor(opts.max_outlier_fraction * len(observations)))
    while True:
        ch = full.subset(keep)
        best, cands = _solve_once(ch, opts)
        res = ch.sample_residuals(best.X, best.Z)
        if not opts.reject_outliers:
            break
        rp = np.array([r.reproj_px for r in res])
        limit = max(opts.outlier_floor_px, opts.outlier_factor * float(np.median(rp)))
        worst = int(np.argmax(rp))
        if rp[worst] <= limit:
            break
        if len(rejected) >= max_reject or len(keep) - 1 < opts.min_samples:
            raise CalibrationError(
                f"the samples do not fit one {setup} transform: after rejecting "
                f"{len(rejected)} outlier(s) sample {res[worst].id} still has a reprojection "
                f"error of {rp[worst]:.1f} px "
                f"(limit {limit:.1f} px, median {np.median(rp):.1f} px). Check that the "
                f"set-up is really {setup}, the board is rigidly mounted, and the robot "
                "reports the pose of the same TCP for every sample")
        r = res[worst]
        rejected[r.id] = (f"outlier: reprojection {r.reproj_px:.2f} px > {limit:.2f} px "
                          f"(translation {r.translation_mm:.1f} mm, rotation "
                          f"{r.rotation_deg:.2f} deg)")
        _check([ch.obs[i] for i in range(len(keep)) if i != worst], opts)
        keep.pop(worst)
    sol = Solution(setup, best.X, best.Z, best.name, res, cands,
                   [o.id for o in ch.obs], rejected)
    if sol.reproj_rms_px > opts.max_reproj_rms_px:
        raise CalibrationError(
            f"the samples do not fit one {setup} transform: residuals {sol.reproj_rms_px:.1f} px"
            f" RMS ({sol.translation_rms_mm:.1f} mm, {sol.rotation_rms_deg:.2f} deg) with the "
            f"best method ({best.name}). Check that the set-up is really {setup}, that the "
            "board settings match the printed board, and that the robot reports the pose of "
            "the TCP the board (or camera) is mounted on")
    if sol.reproj_rms_px > 3.0:
        sol.warnings.append(
            f"large residuals ({sol.reproj_rms_px:.1f} px RMS, {sol.translation_rms_mm:.1f} "
            f"mm): check the set-up ({setup}), the board dimensions and the robot TCP")
    if opts.jackknife:
        _jackknife(ch, sol, opts)
    sol.solve_s = time.perf_counter() - t0
    return sol


def _jackknife(ch: _Chain, sol: Solution, opts: SolveOptions) -> None:
    n = len(ch.obs)
    if n < 4:
        return
    dts, drs, dps, loo = [], [], [], []
    X0 = sol.X
    probe = np.array([0.0, 0.0, 2.0])  # 2 m in front of the camera
    for i in range(n):
        keep = [j for j in range(n) if j != i]
        sub = ch.subset(keep)
        if opts.refine:
            X, Z = _refine(sub, sol.X, sol.Z)
        else:
            m = sol.method.split("+")[0]
            r = _closed_form(sub, m)
            if r.error:
                continue
            X, Z = r.X, r.Z
        dts.append(X[:3, 3] - X0[:3, 3])
        dR = X0[:3, :3].T @ X[:3, :3]
        drs.append(cv2.Rodrigues(dR)[0].ravel())
        dps.append(X[:3, :3] @ probe + X[:3, 3] - (X0[:3, :3] @ probe + X0[:3, 3]))
        one = ch.subset([i])
        loo.append(one.sample_residuals(X, Z)[0])
    if len(dts) < 3:
        return
    k = len(dts)

    def spread(v: list[np.ndarray]) -> float:
        a = np.array(v)
        a = a - a.mean(axis=0)
        return float(np.sqrt((k - 1) / k * np.sum(a ** 2)))

    sol.uncertainty_translation_mm = spread(dts) * 1000.0
    sol.uncertainty_rotation_deg = float(np.degrees(spread(drs)))
    sol.uncertainty_point_2m_mm = spread(dps) * 1000.0
    sol.loo = loo
