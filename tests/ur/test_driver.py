"""URRobot through the real ur_rtde client against the emulator process: readings, motion,
speed scaling, TCP check, speed slider, digital inputs, connect-time errors, config errors."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from drivers.base import MotionState
from drivers.ur import (
    URConfigError,
    URConnectionError,
    UREmergencyStopError,
    URNotInRemoteControlError,
    URProgramNotRunningError,
    URProtectiveStopError,
    URRobot,
    URRobotConfig,
    URRobotNotReadyError,
    URUnknownVariableError,
    make_ur_robot_from_config,
)
from drivers.ur.kinematics import URKinematics, rotvec_to_matrix
from runtime.config import load_scenario

pytestmark = pytest.mark.timeout(60)

DOWN = [3.14159, 0.0, 0.0]
FAR = [-1.5, -1.5, 0.25]  # > 1.6 m from the workspace: s = 1


def test_every_reading_equals_what_the_emulator_sent(emulator, robot_factory, wait_until):
    ctl = emulator.control
    robot = robot_factory(emulator, keep_readings=5000)
    t_start = robot.read_latest().controller_time_s

    def until_read(pred, what):  # wait for a reading that shows the change (not for a time)
        wait_until(lambda: pred(robot.read_latest()), 20, what)

    robot.move_l([0.45, 0.15, 0.25] + DOWN, 0.25, 1.2)  # q and the pose change throughout
    until_read(lambda r: r.controller_time_s > t_start + 0.1, "0.1 s of the motion")
    bits = (1 << 63) | 0b101
    ctl.set_digital_inputs(bits)
    until_read(lambda r: r.digital_inputs == bits, "the digital inputs")
    ctl.set_human([0.45, 1.2, 0.25])  # s drops as the arm approaches
    t_human = robot.read_latest().controller_time_s
    until_read(lambda r: r.controller_time_s > t_human + 0.1, "0.1 s with the operator near")
    ctl.set_speed_slider(0.8)
    until_read(lambda r: r.speed_slider == 0.8, "the speed slider")
    t_end = robot.read_latest().controller_time_s
    until_read(lambda r: r.controller_time_s > t_end + 0.1, "0.1 s more")
    readings = [r for r in robot.recent_readings() if r.controller_time_s > t_start]
    rows = {row["timestamp"]: row for row in ctl.history(since_timestamp=t_start)}
    assert len(readings) > 50
    kin = URKinematics("UR5e")
    seen = set()
    for r in readings:
        row = rows[r.controller_time_s]  # every reading is a package the emulator sent...
        assert row["sent_monotonic_s"] is not None and r.t_s >= row["sent_monotonic_s"]
        # ...and equals it, field by field, bit for bit
        assert r.q_rad.tolist() == row["actual_q"]
        assert r.tcp_pose.tolist() == row["actual_TCP_pose"]
        assert r.speed_scaling == row["speed_scaling"]
        assert r.speed_slider == row["target_speed_fraction"]
        assert r.robot_mode == row["robot_mode"] and r.safety_mode == row["safety_mode"]
        assert r.runtime_state == row["runtime_state"]
        assert r.digital_inputs == row["actual_digital_input_bits"]
        assert r.protective_stop == bool(row["safety_status_bits"] >> 2 & 1)
        assert r.emergency_stop == bool(row["safety_status_bits"] >> 7 & 1)
        assert r.program_running == (row["runtime_state"] == 2)
        np.testing.assert_allclose(r.x_r_m, kin.fk_position(r.q_rad), atol=1e-12)
        assert r.connected
        seen.add((r.speed_scaling, r.speed_slider, r.digital_inputs))
    assert len(seen) >= 3  # the values changed during the window and the readings followed
    ts = np.array([r.controller_time_s for r in readings])
    assert np.all(np.diff(ts) > 0)  # one reading per package, in order
    steps = np.diff(ts) / 0.002
    assert np.allclose(steps, np.round(steps), atol=1e-6)  # the 500 Hz grid
    assert robot.frequency_hz == 500.0


def test_move_l_reaches_the_pose_with_progress(robot, emulator, wait_until, settled):
    target = [0.45, 0.1, 0.2] + DOWN
    robot.move_l(target, 0.1, 1.2)
    progress = []
    st = robot.motion_status()
    while st.state is MotionState.MOVING:
        progress.append(st.progress)
        time.sleep(0.01)
        st = robot.motion_status()
    assert st.state is MotionState.DONE and st.progress == 1.0, st
    # how many polls fall in the ~1.5 s motion depends on the machine: a few intermediate
    # values, never decreasing, is what the driver must give
    assert progress == sorted(progress)
    assert len({p for p in progress if 0.0 < p < 1.0}) >= 3, progress
    r = settled(robot)
    np.testing.assert_allclose(r.tcp_pose[:3], target[:3], atol=1e-9)
    assert emulator.control.motion_log()[-1]["outcome"] == "done"
    assert robot.stats["last_command_roundtrip_s"] is not None


def test_move_l_position_only_keeps_the_orientation(robot, wait_motion):
    before = robot.read_latest().tcp_pose.copy()
    robot.move_l([0.40, 0.0, 0.25], 0.25, 1.2)
    assert wait_motion(robot).state is MotionState.DONE
    after = robot.read_latest().tcp_pose
    np.testing.assert_allclose(after[:3], [0.40, 0.0, 0.25], atol=1e-9)
    np.testing.assert_allclose(rotvec_to_matrix(after[3:]), rotvec_to_matrix(before[3:]),
                               atol=1e-9)


def test_move_j_and_named_poses(emulator, wait_motion):
    cfg = load_scenario("paper-real-calm")
    robot = make_ur_robot_from_config(cfg.robot, host=emulator.host, reconnect_interval_s=0.2)
    robot.connect()
    try:
        assert {"home", "pick", "pick:above", "box1", "box4:above"} <= set(robot.cfg.named_poses)
        robot.move_to("box1:above", speed=1.0)
        assert wait_motion(robot).state is MotionState.DONE
        b = cfg.robot.boxes[0].position_m
        np.testing.assert_allclose(robot.read_latest().tcp_pose[:3],
                                   [b[0], b[1], b[2] + cfg.robot.approach_height_m], atol=1e-9)
        robot.move_to("pick:above", joint=True, speed=3.0)  # moveJ, the controller's IK
        assert wait_motion(robot).state is MotionState.DONE
        p = cfg.robot.pick_position_m
        np.testing.assert_allclose(robot.read_latest().x_r_m,
                                   [p[0], p[1], p[2] + cfg.robot.approach_height_m], atol=1e-6)
        q = robot.read_latest().q_rad + np.array([0.2, -0.1, 0.1, 0.0, 0.0, 0.3])
        robot.move_j(q, 0.5, 1.0)
        st = wait_motion(robot)
        assert st.state is MotionState.DONE and st.target == tuple(q)
        np.testing.assert_allclose(robot.read_latest().q_rad, q, atol=1e-9)
        with pytest.raises(KeyError, match="no named pose"):
            robot.move_to("box9")
        with pytest.raises(ValueError, match="speed_radps"):
            robot.move_j(q, 10.0, 1.0)
        with pytest.raises(ValueError, match="finite"):
            robot.move_l([0.5, math.nan, 0.2], 0.1, 1.0)
    finally:
        robot.disconnect()


def test_stop_ends_an_async_motion_short_of_the_target(robot, emulator, wait_until, settled):
    robot.move_l([0.45, -0.2, 0.2] + DOWN, 0.1, 1.2)
    wait_until(lambda: robot.motion_status().progress > 0.2, 5, "motion under way")
    robot.stop()
    st = wait_until(lambda: (s := robot.motion_status()).state is not MotionState.MOVING and s,
                    5, "stop")
    assert st.state is MotionState.STOPPED and 0.2 < st.progress < 1.0
    r0 = settled(robot)
    later = wait_until(lambda: (r := robot.read_latest()).controller_time_s
                       > r0.controller_time_s + 0.1 and r, 20, "0.1 s of controller time")
    assert later.tcp_pose[1] == r0.tcp_pose[1]  # standing still
    assert emulator.control.motion_log()[-1]["outcome"] == "stopped"


def _timed_move(robot, emulator, wait_motion, y):
    robot.move_l([0.45, y, 0.2] + DOWN, 0.25, 1.2)
    assert wait_motion(robot).state is MotionState.DONE
    m = emulator.control.motion_log()[-1]
    return m["end_timestamp"] - m["start_timestamp"]


def test_speed_scaling_lengthens_the_motion(emulator, robot_factory, wait_motion):
    robot = robot_factory(emulator, keep_readings=5000)
    ctl = emulator.control
    ctl.set_human(FAR)
    t_full = _timed_move(robot, emulator, wait_motion, 0.2)
    # the operator 0.9-1.1 m from the whole path: the staircase gives s = 0.5
    ctl.set_human([0.45, -0.9, 0.2])
    t0 = robot.read_latest().controller_time_s
    t_half = _timed_move(robot, emulator, wait_motion, 0.0)
    assert t_full == pytest.approx(0.2 / 0.25, abs=0.01)
    assert t_half == pytest.approx(2 * t_full, rel=0.02)
    after = [r for r in robot.recent_readings() if r.controller_time_s >= t0]  # t0: at rest
    during = [r for r in after if 0.001 < r.tcp_pose[1] < 0.199]
    assert during and {r.speed_scaling for r in during} == {0.5}
    # what the driver saw takes as long, in controller time: the motion's start and end (the
    # emulator's log) lie between the readings either side of leaving and of arriving. A
    # loaded machine makes the driver miss packages (ur_rtde keeps the newest), so the
    # readings' gaps, not a fixed tolerance, bound the times.
    m = emulator.control.motion_log()[-1]
    i_left = next(i for i, r in enumerate(after) if r.tcp_pose[1] < 0.2 - 1e-9)
    i_arr = next(i for i, r in enumerate(after) if r.tcp_pose[1] <= 1e-9)
    assert 0 < i_left < i_arr
    tick = 0.002 + 1e-9  # the log's times may be one control cycle off the pose (start, done)
    for i, t in ((i_left, m["start_timestamp"]), (i_arr, m["end_timestamp"])):
        assert after[i - 1].controller_time_s - tick <= t <= after[i].controller_time_s + tick


def test_speed_slider_is_off_by_default_and_scales_when_enabled(emulator, robot_factory,
                                                                wait_until, wait_motion):
    robot = robot_factory(emulator)
    with pytest.raises(URConfigError, match="enable_speed_slider"):
        robot.set_speed_slider(0.5)
    assert emulator.control.status()["speed_slider"] == 1.0
    t_full = _timed_move(robot, emulator, wait_motion, 0.1)
    robot.disconnect()
    robot = robot_factory(emulator, enable_speed_slider=True, speed_slider_fraction=0.5)
    wait_until(lambda: robot.read_latest().speed_slider == 0.5, 2, "slider in the stream")
    r = robot.read_latest()
    assert r.speed_scaling == 1.0 and r.speed_scaling_combined == 0.5
    t_slow = _timed_move(robot, emulator, wait_motion, 0.0)
    assert t_slow == pytest.approx(2 * t_full, rel=0.03)
    robot.set_speed_slider(1.0)
    wait_until(lambda: robot.read_latest().speed_slider == 1.0, 2, "slider back")


def test_tcp_offset_is_checked_against_the_controller(emulator_factory, robot_factory):
    emu = emulator_factory("--tcp-offset", "0,0,0.1,0,0,0")
    good = robot_factory(emu, tcp_offset=(0, 0, 0.1, 0, 0, 0))
    r = good.read_latest()
    np.testing.assert_allclose(r.x_r_m, r.tcp_pose[:3], atol=1e-9)
    assert good.tcp_check_error_m < 1e-9
    good.disconnect()
    flange = robot_factory(emu)  # no offset configured: x_r is the flange, 0.1 m up the tool
    r = flange.read_latest()
    tool_z = rotvec_to_matrix(r.tcp_pose[3:])[:, 2]
    np.testing.assert_allclose(r.x_r_m, r.tcp_pose[:3] - 0.1 * tool_z, atol=1e-9)
    assert r.x_r_m[2] == pytest.approx(r.tcp_pose[2] + 0.1, abs=1e-6)
    flange.disconnect()
    bad = robot_factory(emu, connect=False, tcp_offset=(0, 0, 0.2, 0, 0, 0))
    with pytest.raises(URConfigError, match=r"tcp_offset.*100\.0 mm"):
        bad.connect()
    assert not bad.is_connected


def test_digital_inputs_reach_the_readings(robot, emulator, wait_until):
    emulator.control.set_digital_input(3, True, duration_s=0.3)
    wait_until(lambda: robot.read_latest().digital_inputs >> 3 & 1, 2, "DI3 high")
    wait_until(lambda: not robot.read_latest().digital_inputs >> 3 & 1, 2, "DI3 low again")


def test_read_fresh_and_ages(robot):
    asked = time.monotonic()
    r = robot.read_fresh()
    # fresh when it was handed out (how long this thread then waits for the CPU is not the
    # driver's doing)
    assert asked - robot.cfg.stale_after_s < r.t_s <= time.monotonic()
    assert robot.control_ready and robot.packages_received > 0
    assert robot.status_bits == {"robot_status_bits": 0b11, "safety_status_bits": 0b1}
    np.testing.assert_allclose(robot.flange_pose(r)[:3], r.tcp_pose[:3], atol=1e-9)


def test_cb3_controller_at_125_hz(emulator_factory, robot_factory, wait_motion, wait_until):
    emu = emulator_factory(controller_version="3.15.0.0")
    robot = robot_factory(emu, keep_readings=200)
    assert robot.frequency_hz == 125.0
    wait_until(lambda: len(robot.recent_readings()) >= 30, 20, "30 readings")
    ts = np.array([r.controller_time_s for r in robot.recent_readings()])
    assert np.allclose(np.diff(ts) / 0.008, np.round(np.diff(ts) / 0.008), atol=1e-6)
    robot.move_l([0.45, 0.05, 0.2] + DOWN, 0.25, 1.2)
    assert wait_motion(robot).state is MotionState.DONE


# ---------------------------------------------------------------- connect-time errors


def _connect_error(emulator, robot_factory, exc, match, **fields):
    robot = robot_factory(emulator, connect=False, **fields)
    t0 = time.monotonic()
    with pytest.raises(exc, match=match):
        robot.connect()
    assert not robot.is_connected
    return time.monotonic() - t0


def test_connect_error_host_unreachable(free_host, robot_factory):
    robot = URRobot(URRobotConfig(host=free_host))
    with pytest.raises(URConnectionError, match="cannot reach the controller"):
        robot.connect()
    assert not robot.is_connected


def test_connect_error_local_control(emulator, robot_factory):
    emulator.control.set_remote_control(False)
    _connect_error(emulator, robot_factory, URNotInRemoteControlError, "Remote Control")


def test_connect_error_protective_stop_but_read_only_connects(emulator, robot_factory):
    emulator.control.protective_stop()
    _connect_error(emulator, robot_factory, URProtectiveStopError, "protective stop")
    ro = robot_factory(emulator, read_only=True)
    r = ro.read_latest()
    assert r.protective_stop and r.speed_scaling == 0.0 and not ro.control_ready


def test_connect_error_emergency_stop_and_powered_off(emulator, robot_factory):
    emulator.control.emergency_stop()
    _connect_error(emulator, robot_factory, UREmergencyStopError, "emergency stop")
    emulator.control.release_emergency_stop()
    _connect_error(emulator, robot_factory, URRobotNotReadyError, "POWER_OFF")


def test_connect_error_unknown_variable(emulator, robot_factory):
    emulator.control.reject_variable("actual_q")
    robot = robot_factory(emulator, connect=False)
    with pytest.raises(URUnknownVariableError) as ei:
        robot.connect()
    assert ei.value.variables == ["actual_q"] and "actual_q" in str(ei.value)


def test_connect_error_frozen_stream(emulator, robot_factory):
    emulator.control.freeze()
    dt = _connect_error(emulator, robot_factory, URConnectionError, "sent nothing",
                        connect_timeout_s=3.0)
    assert dt < 30  # it gives up (connect_timeout_s 3 s and ur_rtde's 2.5 s): no hang


@pytest.mark.slow  # ur_rtde waits its fixed 5 s for the script to start
def test_connect_error_program_not_running(emulator, robot_factory):
    emulator.control.refuse_scripts(True)
    _connect_error(emulator, robot_factory, URProgramNotRunningError, "control script")


# ---------------------------------------------------------------- configuration


def test_config_errors_name_the_field():
    with pytest.raises(URConfigError, match="URRobotConfig: host"):
        URRobotConfig(host="")
    with pytest.raises(URConfigError, match="tcp_offset: expected 6 numbers"):
        URRobotConfig(host="h", tcp_offset=(0, 0, 0.1))
    with pytest.raises(URConfigError, match="speed_slider_fraction: set, but"):
        URRobotConfig(host="h", speed_slider_fraction=0.5)
    with pytest.raises(URConfigError, match="lost_after_s"):
        URRobotConfig(host="h", stale_after_s=2.0, lost_after_s=1.0)
    with pytest.raises(URConfigError, match=r"cell.toml: robot\.ur\.stale_afer_s: unknown key"):
        URRobotConfig.from_mapping({"host": "h", "stale_afer_s": 1}, "cell.toml", "robot.ur.")
    with pytest.raises(URConfigError, match=r"cell.toml: robot\.ur\.model: expected one of"):
        URRobotConfig.from_mapping({"host": "h", "model": "UR7"}, "cell.toml", "robot.ur.")
    cfg = URRobotConfig.from_mapping({"host": "h", "tcp_offset": [0, 0, 0.1, 0, 0, 0]}, "x")
    assert cfg.tcp_offset == (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    assert URRobot("h", stale_after_s=0.3).cfg.stale_after_s == 0.3


def test_the_receiver_process_runs_at_its_configured_nice_value(emulator, robot_factory,
                                                                 wait_until, thread_nices):
    import os

    robot = robot_factory(emulator, reader_nice=7)  # raising a nice value needs no privilege
    pid = robot._r.pid
    assert pid != os.getpid()  # the receive interface is polled in a process of its own
    # every thread of it, ur_rtde's own receive thread too (created after the nice value)
    nices = thread_nices(pid)
    assert len(nices) >= 2 and set(nices) == {7}
    n = robot.packages_received
    wait_until(lambda: robot.packages_received > n + 50, 20, "readings at nice 7")
    robot.disconnect()  # one control interface at a time holds the input registers
    assert robot.stats["receiver_processes_ended"] >= 1
    # the default leaves the receiver at the driver's own priority
    plain = robot_factory(emulator)
    assert set(thread_nices(plain._r.pid)) == {os.getpriority(os.PRIO_PROCESS, 0)}
    for bad in (25, -21, 1.5, True):
        with pytest.raises(URConfigError, match="reader_nice"):
            URRobotConfig(host="127.0.0.2", reader_nice=bad)
