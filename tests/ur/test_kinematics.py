"""UR kinematics: hand-derived known poses, invariants, IK round trips, rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.ur.kinematics import (
    DH_PARAMETERS,
    HOME_Q,
    IKError,
    SeededIK,
    URKinematics,
    matrix_to_pose,
    matrix_to_rotvec,
    pose_to_matrix,
    rotvec_to_matrix,
)

UR5E = DH_PARAMETERS["UR5e"]


def test_ur5e_zero_configuration_closed_form():
    # all joints at 0: the arm lies along -x; frames only rotate by the alphas: Rx(pi/2)
    t = URKinematics("UR5e").fk_flange(np.zeros(6))
    d1, _, _, d4, d5, d6 = UR5E.d
    a2, a3 = UR5E.a[1], UR5E.a[2]
    np.testing.assert_allclose(t[:3, 3], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-12)
    np.testing.assert_allclose(t[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    assert t[0, 3] == pytest.approx(-0.8172)


def test_ur5e_upright_configuration_hand_derived():
    # q = [0, -pi/2, 0, -pi/2, 0, 0]: upper arm and forearm straight up; derived frame by
    # frame: x = 0, y = -(d4 + d6), z = d1 + |a2| + |a3| + d5, tool axis along -y
    q = [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0]
    t = URKinematics("UR5e").fk_flange(q)
    d1, _, _, d4, d5, d6 = UR5E.d
    a2, a3 = UR5E.a[1], UR5E.a[2]
    np.testing.assert_allclose(t[:3, 3], [0.0, -(d4 + d6), d1 - a2 - a3 + d5], atol=1e-12)
    assert t[2, 3] == pytest.approx(1.0794)
    np.testing.assert_allclose(t[:3, :3], [[-1, 0, 0], [0, 0, -1], [0, -1, 0]], atol=1e-12)


def test_base_rotation_rotates_the_whole_arm():
    kin = URKinematics("UR5e")
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 6)
        th = rng.uniform(-math.pi, math.pi)
        rz = np.eye(4)
        rz[:2, :2] = [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]
        q2 = q.copy()
        q2[0] += th
        np.testing.assert_allclose(kin.fk(q2), rz @ kin.fk(q), atol=1e-12)


def test_shoulder_to_wrist_distance_depends_on_elbow_only():
    # law of cosines in the arm plane: frame 4's origin seen from frame 1's, without the d4
    # offset along joint 2's axis, is |a2 + a3 e^(i q3)| away whatever the other joints
    a2, a3 = UR5E.a[1], UR5E.a[2]
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 6)
        pts = _joint_origins(q)
        z1 = np.array([math.sin(q[0]), -math.cos(q[0]), 0.0])
        v = pts[4] - pts[1]
        assert np.dot(v, z1) == pytest.approx(UR5E.d[3], abs=1e-12)
        planar = v - np.dot(v, z1) * z1
        expected = math.sqrt(a2 * a2 + a3 * a3 + 2 * a2 * a3 * math.cos(q[2]))
        assert np.linalg.norm(planar) == pytest.approx(expected, abs=1e-12)


def _joint_origins(q):
    """Origins of DH frames 0..6, by an independent matrix chain."""
    pts = [np.zeros(3)]
    t = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(UR5E.alpha[i]), math.sin(UR5E.alpha[i])
        rz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        tz = np.eye(4)
        tz[2, 3] = UR5E.d[i]
        tx = np.eye(4)
        tx[0, 3] = UR5E.a[i]
        rx = np.array([[1, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]])
        t = t @ rz @ tz @ tx @ rx
        pts.append(t[:3, 3].copy())
    return pts


def test_fast_fk_matches_an_independent_matrix_chain_and_batch():
    kin = URKinematics("UR5e")
    rng = np.random.default_rng(3)
    qs = rng.uniform(-2 * math.pi, 2 * math.pi, (50, 6))
    batch = kin.fk_batch(qs)
    for q, tb in zip(qs, batch, strict=True):
        np.testing.assert_allclose(kin.fk(q)[:3, 3], _joint_origins(q)[6], atol=1e-12)
        np.testing.assert_allclose(kin.fk(q), tb, atol=1e-12)


@pytest.mark.parametrize("model", sorted(DH_PARAMETERS))
@pytest.mark.parametrize("tcp", [None, (0.01, -0.02, 0.15, 0.1, -0.2, 0.3)])
def test_ik_round_trip(model, tcp):
    kin = URKinematics(model, tcp)
    rng = np.random.default_rng(4)
    for _ in range(200):
        q = rng.uniform(-math.pi, math.pi, 6)
        target = kin.fk(q)
        sols = kin.ik_all(target)
        assert sols, "a pose reached by FK must have an IK solution"
        for s in sols:  # every solution reaches the pose
            np.testing.assert_allclose(kin.fk(s), target, atol=1e-9)
        # q itself is among the solutions (mod 2 pi), and seeding with it returns it
        d = min(np.max(np.abs(np.angle(np.exp(1j * (s - q))))) for s in sols)
        assert d < 1e-7
        np.testing.assert_allclose(kin.ik(target, seed=q), q, atol=1e-7)


def test_ik_unwraps_towards_the_seed_within_joint_limits():
    kin = URKinematics("UR5e")
    q = np.array([-3.0, -1.2, 1.5, -1.9, -1.57, 2.9])
    seed = q + np.array([2 * math.pi, 0, 0, 0, 0, -2 * math.pi]) + 0.01
    got = kin.ik(kin.fk(q), seed=seed)
    np.testing.assert_allclose(got, q + np.array([2 * math.pi, 0, 0, 0, 0, -2 * math.pi]),
                               atol=1e-9)
    assert np.all(np.abs(got) <= 2 * math.pi)


def test_ik_out_of_reach_raises():
    kin = URKinematics("UR5e")
    with pytest.raises(IKError, match="out of reach"):
        kin.ik([1.5, 0.0, 0.3, math.pi, 0, 0])
    assert kin.ik_all([1.5, 0.0, 0.3, math.pi, 0, 0]) == []


def test_seeded_ik_is_continuous_along_a_path_and_nan_out_of_reach():
    kin = URKinematics("UR5e")
    ik = SeededIK(kin)
    prev = None
    for y in np.linspace(0.0, 0.65, 60):
        q = ik([0.45, y, 0.2, math.pi, 0, 0])
        np.testing.assert_allclose(kin.fk_position(q), [0.45, y, 0.2], atol=1e-9)
        if prev is not None:
            assert np.max(np.abs(q - prev)) < 0.2  # no branch jumps between close poses
        prev = q
    assert np.all(np.isnan(ik([2.0, 0, 0, 0, 0, 0])))


def test_default_seed_is_the_home_configuration():
    kin = URKinematics("UR5e")
    np.testing.assert_allclose(kin.ik(kin.fk(HOME_Q)), HOME_Q, atol=1e-9)


def test_rotation_vector_round_trips_including_near_pi():
    rng = np.random.default_rng(5)
    for _ in range(200):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        for angle in (rng.uniform(0, math.pi), math.pi - 1e-7, 1e-10):
            r = rotvec_to_matrix(axis * angle)
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(r)), r, atol=1e-9)
    pose = [0.1, -0.2, 0.3, 3.14159, 0.0, 0.0]
    np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(pose_to_matrix(pose))),
                               pose_to_matrix(pose), atol=1e-12)


def test_bad_inputs_have_clear_errors():
    with pytest.raises(ValueError, match="unknown UR model"):
        URKinematics("UR7")
    with pytest.raises(ValueError, match="tcp_offset"):
        URKinematics("UR5e", [0, 0, 0.1])
    with pytest.raises(ValueError, match="6 joint angles"):
        URKinematics("UR5e").fk([0, 0, 0])
    with pytest.raises(ValueError, match="6 values"):
        pose_to_matrix([1, 2, 3])
