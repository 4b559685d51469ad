"""Forward and inverse kinematics of Universal Robots e-Series arms from their nominal DH tables.

What it is for: the learning feature x_r is the end-effector position computed from the
*measured* joint angles (the paper, Sec. III), and the simulators need joint angles for the
Cartesian poses they move through. Everything here is plain numpy / math, no controller calls.

Conventions (those of the UR controller):
- Poses are ``[x, y, z, rx, ry, rz]`` in metres and an axis-angle rotation vector in radians,
  in the robot base frame. Homogeneous transforms are 4x4 numpy arrays.
- Standard DH, joint i: ``Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, with UR's published nominal
  parameters (a real arm's calibrated kinematics differ by a few millimetres; the controller's
  own TCP pose is the reference, see :class:`drivers.ur.driver.URRobot`'s TCP check).
- The TCP offset is a pose of the TCP in the flange frame (what the teach pendant calls the TCP).

The inverse kinematics is analytic (up to 8 solutions, the classic 6R derivation for arms with
three parallel middle axes); :meth:`URKinematics.ik` returns the solution closest to a seed,
each joint unwrapped by multiples of 2 pi towards the seed inside the +/- 2 pi joint range, so
consecutive poses give continuous joint trajectories.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DH_PARAMETERS",
    "DHParameters",
    "IKError",
    "SeededIK",
    "URKinematics",
    "kinematics_for_model",
    "matrix_to_pose",
    "matrix_to_rotvec",
    "pose_to_matrix",
    "rotvec_to_matrix",
]

TWO_PI = 2.0 * math.pi
JOINT_LIMIT_RAD = TWO_PI  # every UR e-Series joint turns +/- 360 degrees


class IKError(ValueError):
    """No joint solution for a pose (out of reach or numerically invalid)."""


@dataclass(frozen=True)
class DHParameters:
    """Standard DH table of a 6R UR arm (metres, radians)."""

    model: str
    d: tuple[float, float, float, float, float, float]
    a: tuple[float, float, float, float, float, float]
    alpha: tuple[float, float, float, float, float, float]


_HALF_PI = math.pi / 2.0
_ALPHA = (_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0)

# Nominal values published by Universal Robots ("DH parameters for calculations of kinematics
# and dynamics").
DH_PARAMETERS: dict[str, DHParameters] = {
    "UR3e": DHParameters("UR3e", (0.15185, 0.0, 0.0, 0.13105, 0.08535, 0.0921),
                         (0.0, -0.24355, -0.2132, 0.0, 0.0, 0.0), _ALPHA),
    "UR5e": DHParameters("UR5e", (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
                         (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0), _ALPHA),
    "UR10e": DHParameters("UR10e", (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
                          (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0), _ALPHA),
    "UR16e": DHParameters("UR16e", (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
                          (0.0, -0.4784, -0.36, 0.0, 0.0, 0.0), _ALPHA),
}


# --------------------------------------------------------------------------- rotations, poses


def rotvec_to_matrix(rotvec: Sequence[float]) -> np.ndarray:
    """3x3 rotation matrix of an axis-angle vector (Rodrigues)."""
    rx, ry, rz = (float(v) for v in rotvec)
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    if theta < 1e-12:
        return np.eye(3)
    kx, ky, kz = rx / theta, ry / theta, rz / theta
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    return np.array([
        [c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
        [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
        [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v],
    ])


def matrix_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """Axis-angle vector (angle in [0, pi]) of a 3x3 rotation matrix."""
    r = np.asarray(rot, dtype=float)
    cos_t = (r[0, 0] + r[1, 1] + r[2, 2] - 1.0) / 2.0
    cos_t = min(1.0, max(-1.0, cos_t))
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    theta = math.atan2(0.5 * float(np.linalg.norm(w)), cos_t)  # better than acos near 0, pi
    if theta < 1e-9:
        return w / 2.0  # first order: R ~ I + [rotvec]x
    if math.pi - theta < 1e-4:
        # near pi the antisymmetric part vanishes: k k^T = (sym(R) - cos(t) I) / (1 - cos(t))
        b = ((r + r.T) / 2.0 - cos_t * np.eye(3)) / (1.0 - cos_t)
        i = int(np.argmax(np.diag(b)))
        axis = b[:, i] / math.sqrt(max(b[i, i], 1e-300))
        # the sign: what is left of the antisymmetric part (none at exactly pi)
        if float(np.dot(axis, w)) < 0.0:
            axis = -axis
        return axis / np.linalg.norm(axis) * theta
    return w / (2.0 * math.sin(theta)) * theta


def pose_to_matrix(pose: Sequence[float]) -> np.ndarray:
    """4x4 transform of a ``[x, y, z, rx, ry, rz]`` pose."""
    p = [float(v) for v in pose]
    if len(p) != 6:
        raise ValueError(f"a pose has 6 values [x, y, z, rx, ry, rz], got {len(p)}")
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(p[3:])
    t[:3, 3] = p[:3]
    return t


def matrix_to_pose(t: np.ndarray) -> np.ndarray:
    """``[x, y, z, rx, ry, rz]`` of a 4x4 transform."""
    t = np.asarray(t, dtype=float)
    return np.concatenate([t[:3, 3], matrix_to_rotvec(t[:3, :3])])


def _inv(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    r = t[:3, :3].T
    out[:3, :3] = r
    out[:3, 3] = -r @ t[:3, 3]
    return out


# --------------------------------------------------------------------------- the arm


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([
        [ct, -st * ca, st * sa, a * ct],
        [st, ct * ca, -ct * sa, a * st],
        [0.0, sa, ca, d],
        [0.0, 0.0, 0.0, 1.0],
    ])


class URKinematics:
    """Kinematics of one arm model with an optional TCP offset (pose of the TCP in the flange).

    ``fk*`` methods return the TCP (the flange when no offset is set); ``ik*`` take TCP poses.
    """

    def __init__(self, model: str = "UR5e", tcp_offset: Sequence[float] | None = None) -> None:
        if model not in DH_PARAMETERS:
            raise ValueError(f"unknown UR model {model!r}; known: {', '.join(DH_PARAMETERS)}")
        self.params = DH_PARAMETERS[model]
        self.model = model
        self.tcp_offset = np.zeros(6) if tcp_offset is None else np.array(tcp_offset, float)
        if self.tcp_offset.shape != (6,) or not np.all(np.isfinite(self.tcp_offset)):
            raise ValueError(f"tcp_offset must be 6 finite numbers, got {tcp_offset!r}")
        self._tcp = pose_to_matrix(self.tcp_offset)
        self._tcp_inv = _inv(self._tcp)
        self._d = np.array(self.params.d)
        self._a = np.array(self.params.a)
        self._alpha = np.array(self.params.alpha)
        self._ca = [math.cos(v) for v in self.params.alpha]
        self._sa = [math.sin(v) for v in self.params.alpha]
        self._tcp_rows = self._tcp[:3].ravel().tolist()
        self._tcp_inv_rows = self._tcp_inv[:3].ravel().tolist()

    # ------------------------------------------------------------------ forward
    def fk_flange(self, q: Sequence[float]) -> np.ndarray:
        """4x4 flange transform for joint angles ``q`` (6,)."""
        rows = self._fk_rows(q)
        return np.array([rows[0:4], rows[4:8], rows[8:12], (0.0, 0.0, 0.0, 1.0)])

    def _fk_rows(self, q: Sequence[float]) -> list[float]:
        """The flange transform's top 3x4 block, row-major, in plain floats (fast path)."""
        q = [float(v) for v in q]
        if len(q) != 6:
            raise ValueError(f"expected 6 joint angles, got {len(q)}")
        p = self.params
        # running transform (rotation r, translation t)
        r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        t = [0.0, 0.0, 0.0]
        for i in range(6):
            ct, st = math.cos(q[i]), math.sin(q[i])
            ca, sa = self._ca[i], self._sa[i]
            a, d = p.a[i], p.d[i]
            # DH block: columns x=(ct, st, 0), y=(-st ca, ct ca, sa), z=(st sa, -ct sa, ca),
            # translation (a ct, a st, d)
            m = (ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca)
            tx, ty, tz = a * ct, a * st, d
            nr = [0.0] * 9
            for row in range(3):
                r0, r1, r2 = r[3 * row], r[3 * row + 1], r[3 * row + 2]
                nr[3 * row] = r0 * m[0] + r1 * m[3] + r2 * m[6]
                nr[3 * row + 1] = r0 * m[1] + r1 * m[4] + r2 * m[7]
                nr[3 * row + 2] = r0 * m[2] + r1 * m[5] + r2 * m[8]
                t[row] += r0 * tx + r1 * ty + r2 * tz
            r = nr
        return [r[0], r[1], r[2], t[0], r[3], r[4], r[5], t[1], r[6], r[7], r[8], t[2]]

    def fk(self, q: Sequence[float]) -> np.ndarray:
        """4x4 TCP transform for joint angles ``q``."""
        return self.fk_flange(q) @ self._tcp

    def fk_pose(self, q: Sequence[float]) -> np.ndarray:
        """TCP pose ``[x, y, z, rx, ry, rz]`` for joint angles ``q``."""
        return matrix_to_pose(self.fk(q))

    def fk_position(self, q: Sequence[float]) -> np.ndarray:
        """TCP position (3,) for joint angles ``q``: the x_r feature."""
        return self.fk(q)[:3, 3].copy()

    def fk_batch(self, q: np.ndarray) -> np.ndarray:
        """(N, 4, 4) TCP transforms for (N, 6) joint angles, vectorised."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[-1] != 6:
            raise ValueError(f"expected (N, 6) joint angles, got shape {q.shape}")
        n = q.shape[0]
        t = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        for i in range(6):
            ct, st = np.cos(q[:, i]), np.sin(q[:, i])
            ca, sa = math.cos(self._alpha[i]), math.sin(self._alpha[i])
            a_i, d_i = self._a[i], self._d[i]
            m = np.zeros((n, 4, 4))
            m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 0, 3] = ct, -st * ca, st * sa, a_i * ct
            m[:, 1, 0], m[:, 1, 1], m[:, 1, 2], m[:, 1, 3] = st, ct * ca, -ct * sa, a_i * st
            m[:, 2, 1], m[:, 2, 2], m[:, 2, 3] = sa, ca, d_i
            m[:, 3, 3] = 1.0
            t = t @ m
        return t @ self._tcp

    # ------------------------------------------------------------------ inverse
    def ik_all(self, pose: Sequence[float] | np.ndarray, q6_default: float = 0.0
               ) -> list[np.ndarray]:
        """Every analytic joint solution (each joint in (-pi, pi]) for a TCP pose (6 values or
        a 4x4 transform). Empty when the pose is out of reach. At a wrist singularity
        (q5 ~ 0) q6 is free and set to ``q6_default``."""
        sols = self._solutions(self._flange_rows(pose), q6_default)
        return [np.array([_wrap_pi(v) for v in sol]) for sol in sols]

    def _flange_rows(self, pose: Sequence[float] | np.ndarray) -> list[float]:
        """Top 3x4 block of the flange transform for a TCP pose, in plain floats."""
        t = np.asarray(pose, dtype=float)
        rows = t[:3].ravel().tolist() if t.shape == (4, 4) else _pose_rows(t)
        return _compose(rows, self._tcp_inv_rows)

    def _solutions(self, t: list[float], q6_default: float) -> list[tuple[float, ...]]:
        d1, _, _, d4, d5, d6 = self.params.d
        a2, a3 = self.params.a[1], self.params.a[2]
        r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = t
        # wrist centre (origin of frame 5): the flange minus d6 along the tool axis
        p5x, p5y = px - d6 * r02, py - d6 * r12
        rho = math.hypot(p5x, p5y)
        if rho < abs(d4) - 1e-12 or rho < 1e-12:
            return []
        psi = math.atan2(p5y, p5x)
        phi = math.acos(max(-1.0, min(1.0, d4 / rho)))
        out: list[tuple[float, ...]] = []
        for q1 in (psi + phi + _HALF_PI, psi - phi + _HALF_PI):
            s1, c1 = math.sin(q1), math.cos(q1)
            # the flange's offset along joint 1's z axis fixes q5
            c5 = (px * s1 - py * c1 - d4) / d6
            if abs(c5) > 1.0 + 1e-9:
                continue
            c5 = max(-1.0, min(1.0, c5))
            a5 = math.acos(c5)
            for q5 in (a5, -a5):
                s5 = math.sin(q5)
                if abs(s5) < 1e-9:
                    q6 = q6_default
                else:
                    q6 = math.atan2((-r01 * s1 + r11 * c1) / s5, (r00 * s1 - r10 * c1) / s5)
                s6, c6 = math.sin(q6), math.cos(q6)
                # T14 = inv(T01) T06 inv(T46); frame 4's origin in frame 6 is (-d5 s6, -d5 c6, d6)
                vx, vy, vz = -d5 * s6, -d5 * c6, d6
                pmx = px - (r00 * vx + r01 * vy + r02 * vz)
                pmy = py - (r10 * vx + r11 * vy + r12 * vz)
                pmz = pz - (r20 * vx + r21 * vy + r22 * vz)
                x = c1 * pmx + s1 * pmy
                y = pmz - d1
                u0, u1, u2 = c5 * c6, -c5 * s6, -s5
                m0 = r00 * u0 + r01 * u1 + r02 * u2
                m1 = r10 * u0 + r11 * u1 + r12 * u2
                m2 = r20 * u0 + r21 * u1 + r22 * u2
                q234 = math.atan2(m2, c1 * m0 + s1 * m1)
                c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
                if abs(c3) > 1.0 + 1e-9:
                    continue
                c3 = max(-1.0, min(1.0, c3))
                a3c = math.acos(c3)
                for q3 in (a3c, -a3c):
                    q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * c3)
                    out.append((q1, q2, q3, q234 - q2 - q3, q5, q6))
        return out

    def ik(self, pose: Sequence[float] | np.ndarray, seed: Sequence[float] | None = None,
           tol_m: float = 1e-6) -> np.ndarray:
        """The joint solution for a TCP pose closest to ``seed`` (default: the UR home-like
        configuration with the tool down). Raises :class:`IKError` when out of reach."""
        seed_l = [float(v) for v in (HOME_Q if seed is None else seed)]
        if len(seed_l) != 6 or not all(math.isfinite(v) for v in seed_l):
            raise ValueError(f"seed must be 6 finite joint angles, got {seed!r}")
        target = self._flange_rows(pose)
        best, best_cost = None, math.inf
        for sol in self._solutions(target, seed_l[5]):
            q = []
            cost = 0.0
            for v, s0 in zip(sol, seed_l, strict=True):
                u = _unwrap1(v, s0)
                q.append(u)
                cost += abs(u - s0)
            if cost < best_cost:
                best, best_cost = q, cost
        if best is None:
            raise IKError(f"{self.model}: no joint solution for pose "
                          f"{_fmt_pose(pose)} (out of reach)")
        f = self._fk_rows(best)
        err = math.sqrt((f[3] - target[3]) ** 2 + (f[7] - target[7]) ** 2
                        + (f[11] - target[11]) ** 2)
        if err > tol_m:
            raise IKError(f"{self.model}: inverse kinematics residual {err:.2e} m for pose "
                          f"{_fmt_pose(pose)}")
        return np.array(best)


def _wrap_pi(v: float) -> float:
    return math.atan2(math.sin(v), math.cos(v))


def _unwrap1(v: float, seed: float) -> float:
    """``v`` shifted by a multiple of 2 pi to be closest to ``seed``, inside +/- 2 pi."""
    out = v + round((seed - v) / TWO_PI) * TWO_PI
    if out > JOINT_LIMIT_RAD:
        out -= TWO_PI
    elif out < -JOINT_LIMIT_RAD:
        out += TWO_PI
    return out


def _pose_rows(pose: Sequence[float]) -> list[float]:
    p = [float(v) for v in pose]
    if len(p) != 6:
        raise ValueError(f"a pose has 6 values [x, y, z, rx, ry, rz], got {len(p)}")
    r = rotvec_to_matrix(p[3:]).ravel().tolist()
    return [r[0], r[1], r[2], p[0], r[3], r[4], r[5], p[1], r[6], r[7], r[8], p[2]]


def _compose(a: list[float], b: list[float]) -> list[float]:
    """Product of two transforms given as top 3x4 blocks (row-major)."""
    out = [0.0] * 12
    for i in range(3):
        a0, a1, a2, a3 = a[4 * i], a[4 * i + 1], a[4 * i + 2], a[4 * i + 3]
        for j in range(4):
            out[4 * i + j] = a0 * b[j] + a1 * b[4 + j] + a2 * b[8 + j]
        out[4 * i + 3] += a3
    return out


def _fmt_pose(pose) -> list:
    t = np.asarray(pose, dtype=float)
    return np.round(matrix_to_pose(t) if t.shape == (4, 4) else t, 4).tolist()


# A configuration with the upper arm up, the elbow bent and the tool pointing down: the usual
# "home" of a table-mounted UR, used as the default IK seed.
HOME_Q = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


def unwrap_towards(q: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Shift each joint of ``q`` by a multiple of 2 pi to be closest to ``seed``, staying
    inside the +/- 2 pi joint range."""
    k = np.round((seed - q) / TWO_PI)
    out = q + k * TWO_PI
    out = np.where(out > JOINT_LIMIT_RAD, out - TWO_PI, out)
    return np.where(out < -JOINT_LIMIT_RAD, out + TWO_PI, out)


def kinematics_for_model(model: str, tcp_offset: Sequence[float] | None = None
                         ) -> URKinematics | None:
    """Kinematics of a configured robot model, or None for models without a DH table
    (``generic``)."""
    if model not in DH_PARAMETERS:
        return None
    return URKinematics(model, tcp_offset)


class SeededIK:
    """``pose -> q`` for the simulators: analytic IK seeded with the previous answer, so that a
    moving TCP gives a continuous joint trajectory. Unreachable poses give NaNs (the
    simulators move Cartesian; q is reported, not used to move)."""

    def __init__(self, kin: URKinematics, seed: Sequence[float] | None = None) -> None:
        self.kin = kin
        self.seed = np.array(HOME_Q if seed is None else seed, dtype=float)
        self._last_pose: np.ndarray | None = None
        self._last_q: np.ndarray | None = None

    def __call__(self, pose: Sequence[float]) -> np.ndarray:
        p = np.asarray(pose, dtype=float)
        if self._last_pose is not None and np.array_equal(p, self._last_pose):
            return self._last_q.copy()
        try:
            q = self.kin.ik(p, self.seed)
        except IKError:
            q = np.full(6, np.nan)
        else:
            self.seed = q.copy()
        self._last_pose, self._last_q = p.copy(), q
        return q.copy()

    def set_seed(self, q: Sequence[float]) -> None:
        """Continue from a known joint configuration (after a joint move)."""
        self.seed = np.array(q, dtype=float)
        self._last_pose = self._last_q = None
