"""Calibration poses inside a safe box.

The integrator configures a box (robot base frame, metres) that the TCP may visit without
hitting anything, and a point the tool z axis should roughly aim at: the camera for
eye-to-hand (the board's printed face is along tool +z), the board for eye-in-hand (the camera
looks along tool +z). ``generate_poses`` spreads the TCP positions over the box (a Latin
hypercube: every slice of every axis is visited), aims each one at that point, and tilts and
rolls it by random angles so the rotations between poses are large and about many axes (what
the hand-eye solve needs). Positions are in the box by construction and the box is convex, so
a straight ``move_l`` between two of them stays inside too; the first move starts from the
current TCP, which must therefore be inside the box as well (checked before any motion).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from calibration.geometry import T_to_pose, look_rotation, make_T, pose_to_T, rotvec_to_matrix


@dataclass(frozen=True)
class SafeBox:
    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        for a, b, axis in zip(self.min_m, self.max_m, "xyz", strict=True):
            if not b > a:
                raise ValueError(f"safe box: max_m.{axis} ({b}) must be greater than "
                                 f"min_m.{axis} ({a})")

    def contains(self, p: Sequence[float], tol_m: float = 1e-6) -> bool:
        p = np.asarray(p, dtype=float)[:3]
        return bool(np.all(p >= np.asarray(self.min_m) - tol_m)
                    and np.all(p <= np.asarray(self.max_m) + tol_m))

    def describe(self) -> str:
        lo, hi = self.min_m, self.max_m
        return (f"x {lo[0]:.3f}..{hi[0]:.3f} m, y {lo[1]:.3f}..{hi[1]:.3f} m, "
                f"z {lo[2]:.3f}..{hi[2]:.3f} m")


@dataclass(frozen=True)
class PosePlan:
    """How to generate poses (the [poses] table of the calibration config)."""

    count: int = 20
    holdout: int = 5
    seed: int = 0
    min_tilt_deg: float = 10.0
    max_tilt_deg: float = 25.0
    max_roll_deg: float = 30.0


def generate_poses(box: SafeBox, n: int, aim_at_m: Sequence[float], x_hint: Sequence[float],
                   seed: int = 0, min_tilt_deg: float = 10.0, max_tilt_deg: float = 25.0,
                   max_roll_deg: float = 30.0) -> list[np.ndarray]:
    """``n`` UR-style TCP poses ``[x, y, z, rx, ry, rz]`` in ``box`` (see the module doc).

    ``x_hint``: the tool x axis to stay close to (before the random roll), normally the
    current one, so the wrist stays near where the integrator put it."""
    if n < 1:
        return []
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(box.min_m, float), np.asarray(box.max_m, float)
    # Latin hypercube in [0, 1]^3
    u = np.empty((n, 3))
    for k in range(3):
        u[:, k] = (rng.permutation(n) + rng.uniform(0.1, 0.9, n)) / n
    pos = lo + u * (hi - lo)
    aim = np.asarray(aim_at_m, dtype=float)
    out = []
    for p in pos:
        z = aim - p
        if np.linalg.norm(z) < 1e-3:
            raise ValueError("poses.aim_at_m is inside the safe box: aim at a point away from "
                             "the TCP positions (the camera, or the board)")
        R0 = look_rotation(z, x_hint)
        phi = rng.uniform(0.0, 2 * np.pi)
        tilt = np.radians(rng.uniform(min_tilt_deg, max_tilt_deg))
        axis = np.array([np.cos(phi), np.sin(phi), 0.0])
        roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
        R = R0 @ rotvec_to_matrix(axis * tilt) @ rotvec_to_matrix([0.0, 0.0, roll])
        out.append(T_to_pose(make_T(R, p)))
    return out


def order_poses(poses: Sequence[np.ndarray], start: Sequence[float]) -> list[int]:
    """Visiting order (indices) by nearest neighbour from ``start`` (position only)."""
    left = list(range(len(poses)))
    cur = np.asarray(start, dtype=float)[:3]
    order = []
    while left:
        j = min(left, key=lambda i: float(np.linalg.norm(np.asarray(poses[i][:3]) - cur)))
        order.append(j)
        left.remove(j)
        cur = np.asarray(poses[j][:3])
    return order


def tool_x_axis(tcp_pose: Sequence[float]) -> np.ndarray:
    """The tool x axis (base frame) of a UR-style pose."""
    return pose_to_T(tcp_pose)[:3, 0]
