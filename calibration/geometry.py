"""Rigid-transform helpers shared by the calibration modules.

Conventions: a pose is a 4x4 homogeneous matrix ``T_a_b`` that maps points of frame ``b`` to
frame ``a`` (``p_a = T_a_b @ [p_b, 1]``), metres. The robot reports its TCP pose as UR does:
``[x, y, z, rx, ry, rz]`` with an axis-angle rotation vector in radians (``tcp_pose``).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def rotvec_to_matrix(rvec: Sequence[float]) -> np.ndarray:
    """3x3 rotation matrix from an axis-angle vector (radians)."""
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    return R


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) of a 3x3 rotation matrix."""
    rvec, _ = cv2.Rodrigues(np.asarray(R, dtype=float))
    return rvec.reshape(3)


def make_T(R: np.ndarray, t: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def pose_to_T(pose: Sequence[float]) -> np.ndarray:
    """4x4 transform from a UR-style ``[x, y, z, rx, ry, rz]`` pose."""
    p = np.asarray(pose, dtype=float).reshape(6)
    return make_T(rotvec_to_matrix(p[3:]), p[:3])


def T_to_pose(T: np.ndarray) -> np.ndarray:
    """UR-style ``[x, y, z, rx, ry, rz]`` pose of a 4x4 transform."""
    return np.concatenate([T[:3, 3], matrix_to_rotvec(T[:3, :3])])


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees (0..180)."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def transform_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error in mm, rotation error in degrees) between two transforms."""
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])) * 1000.0
    dr = rotation_angle_deg(T_est[:3, :3].T @ T_true[:3, :3])
    return dt, dr


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (Frobenius norm) to a 3x3 matrix."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def mean_transform(Ts: Sequence[np.ndarray]) -> np.ndarray:
    """Chordal mean of rotations and arithmetic mean of translations."""
    Rs = np.stack([T[:3, :3] for T in Ts])
    ts = np.stack([T[:3, 3] for T in Ts])
    return make_T(project_to_rotation(Rs.sum(axis=0)), ts.mean(axis=0))


def look_rotation(z_dir: Sequence[float], x_hint: Sequence[float]) -> np.ndarray:
    """Rotation whose z axis is ``z_dir`` and whose x axis is as close as possible to
    ``x_hint`` (falls back to another axis when the hint is parallel to ``z_dir``)."""
    z = np.asarray(z_dir, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x_hint, dtype=float) - np.dot(x_hint, z) * z
    if np.linalg.norm(x) < 1e-6:
        alt = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = alt - np.dot(alt, z) * z
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def perturb(T: np.ndarray, rng: np.random.Generator, trans_sigma_m: float,
            rot_sigma_deg: float) -> np.ndarray:
    """``T`` composed with a small random motion (Gaussian translation per axis and a
    Gaussian rotation vector per axis), applied in the frame of ``T`` (as a robot's own pose
    error would be)."""
    dt = rng.normal(0.0, trans_sigma_m, 3) if trans_sigma_m > 0 else np.zeros(3)
    dr = (np.radians(rng.normal(0.0, rot_sigma_deg, 3)) if rot_sigma_deg > 0
          else np.zeros(3))
    return T @ make_T(rotvec_to_matrix(dr), dt)
