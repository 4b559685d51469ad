"""The in-process simulated cell's joint model: real q_rad, move_j at speed x s, move_l
re-orientation (the Cartesian speed law itself is unchanged)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.base import MotionState
from runtime.config import load_scenario
from sim_backends.cell import SimCell


@pytest.fixture
def cell():
    return SimCell(load_scenario("paper-real-calm"), seed=0)


def _run(cell, max_ticks=10_000):
    n = 0
    while cell.robot.motion_status().state is MotionState.MOVING:
        cell.step()
        n += 1
        assert n < max_ticks
    return n


def test_q_rad_is_real_and_follows_the_tcp(cell):
    kin = cell.kinematics
    box = cell.cfg.robot.boxes[0].position_m
    cell.robot.move_l(list(box[:2]) + [box[2] + 0.15] + list(cell.cfg.robot.tool_orientation_rad),
                      0.17, 0.8)
    prev = None
    while cell.robot.motion_status().state is MotionState.MOVING:
        cell.step()
        st = cell.robot.read_latest()
        assert np.all(np.isfinite(st.q_rad))
        np.testing.assert_allclose(kin.fk_position(st.q_rad), st.x_r_m, atol=1e-9)
        if prev is not None:  # continuous: no IK branch flips along the path
            assert np.max(np.abs(st.q_rad - prev)) < 0.1
        prev = st.q_rad


def test_cartesian_speed_law_unchanged(cell):
    start = cell.robot.pos.copy()
    target = start + np.array([0.0, 0.34, 0.0])
    cell.robot.move_l(list(target) + list(cell.cfg.robot.tool_orientation_rad), 0.17, 0.8)
    n = _run(cell)
    # 0.34 m at 0.17 m/s and s = 1 (the operator far away) in ticks of dt
    assert cell.s == 1.0
    assert n == math.ceil(0.34 / 0.17 / cell.dt_s - 1e-9)
    np.testing.assert_array_equal(cell.robot.pos, target)


def test_move_j_reaches_the_joint_target_at_speed_times_s(cell):
    q0 = cell.robot.read_latest().q_rad.copy()
    q1 = q0 + np.array([0.5, -0.2, 0.3, 0.1, 0.0, -0.4])
    cell.robot.move_j(q1, 0.25, 1.0)
    st = cell.robot.motion_status()
    assert st.state is MotionState.MOVING and st.target == tuple(q1)
    n = _run(cell)
    assert n == math.ceil(0.5 / 0.25 / cell.dt_s - 1e-9)
    rs = cell.robot.read_latest()
    np.testing.assert_allclose(rs.q_rad, q1, atol=1e-12)
    np.testing.assert_allclose(cell.kinematics.fk_pose(q1)[:3], rs.x_r_m, atol=1e-12)
    np.testing.assert_allclose(cell.kinematics.fk(q1)[:3, :3],
                               cell.kinematics.fk(rs.q_rad)[:3, :3], atol=1e-9)


def test_move_j_slows_with_the_safety_function():
    cfg = load_scenario("paper-real-calm")
    slow = SimCell(cfg, seed=0)
    fast = SimCell(cfg, seed=0)
    # the operator right next to the pick point: the staircase gives s = 0.25 at 0.6-0.8 m
    for c in (slow, fast):  # the operator stands still where we put them
        c.human.walking = False
        c.human.work_end_s = math.inf
        c.human.cfg = dataclasses.replace(c.human.cfg, jitter_m=0.0)
    slow.human.pos = slow.robot.pos + np.array([0.0, 0.7, 0.0])
    for c in (slow, fast):
        q0 = c.robot.read_latest().q_rad
        c.robot.move_j(q0 + np.array([0, 0, 0, 0, 0, 1.0]), 0.5, 1.0)  # wrist only: TCP still
    n_fast, n_slow = _run(fast), _run(slow)
    assert fast.s == 1.0 and slow.s == 0.25
    assert n_slow == pytest.approx(4 * n_fast, abs=1)


def test_move_l_changes_orientation_when_asked(cell):
    kin = cell.kinematics
    pose = list(cell.robot.pos + [0.05, 0.0, 0.0]) + [0.0, math.pi * 0.9, 0.0]
    cell.robot.move_l(pose, 0.1, 1.0)
    _run(cell)
    rs = cell.robot.read_latest()
    np.testing.assert_allclose(rs.tcp_pose[:3], pose[:3], atol=1e-12)
    np.testing.assert_allclose(kin.fk(rs.q_rad)[:3, :3],
                               kin.fk(kin.ik(pose, rs.q_rad))[:3, :3], atol=1e-9)
    from drivers.ur.kinematics import rotvec_to_matrix
    np.testing.assert_allclose(rotvec_to_matrix(rs.tcp_pose[3:]), rotvec_to_matrix(pose[3:]),
                               atol=1e-9)


def test_move_j_needs_a_kinematic_model():
    cfg = load_scenario("paper-real-calm")
    cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, model="generic"))
    c = SimCell(cfg)
    assert np.all(np.isnan(c.robot.read_latest().q_rad))
    with pytest.raises(NotImplementedError, match="generic"):
        c.robot.move_j([0.0] * 6, 1.0, 1.0)


def test_move_j_refused_in_protective_stop(cell):
    cell.robot.protective_stop = True
    cell.robot.move_j(cell.robot.read_latest().q_rad + 0.1, 1.0, 1.0)
    assert cell.robot.motion_status().state is MotionState.FAILED
