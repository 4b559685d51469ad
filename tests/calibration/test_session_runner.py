"""Session storage, pairing by id, offline solve, and the acquisition runner with simulated
robots (the 6-DoF SimArm, and the simulated cell's robot) and the synthetic camera."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from calibration.detect import BoardDetector
from calibration.geometry import T_to_pose, look_rotation, make_T, transform_error
from calibration.offline import solve_session
from calibration.poses import SafeBox, generate_poses, order_poses
from calibration.runner import Acquisition, AcquisitionError, MotionSettings
from calibration.session import Session, SessionError, load_session, read_image
from calibration.solver import CalibrationError
from drivers.buttons.keyboard import KeyboardButtons
from drivers.perception.extrinsics import CameraExtrinsics
from sim_backends.charuco_render import (
    RenderNoise,
    SimArm,
    SyntheticCamera,
    eye_to_hand_scene,
)

NOISE = RenderNoise(corner_noise_px=0.3, blur_sigma_px=0.7, pixel_noise=2.0)


def _session_from(tmp_path, data, n=None, skip_pose=(), skip_image=()):
    """Write rendered samples into a session as the runner would (ids 1..n)."""
    sc = data.scene
    s = Session.create(tmp_path / "s", sc.setup, sc.board, sc.serial, sc.intrinsics)
    n = n or len(data.images)
    for i in range(n):
        sid = s.new_id()
        if sid not in skip_image:
            s.add_image(sid, data.images[i], float(i))
        if sid not in skip_pose:
            s.add_pose(sid, T_to_pose(data.reported[i]), "calib", float(i))
    s.close()
    return tmp_path / "s"


def test_session_round_trip_and_solve(tmp_path, e2h_20):
    path = _session_from(tmp_path, e2h_20)
    data = load_session(path)
    assert sorted(data.poses) == list(range(1, 21)) and sorted(data.images) == sorted(data.poses)
    img = read_image(data, data.images[3])
    assert np.array_equal(img, e2h_20.images[2])  # lossless
    rep = solve_session(path)
    dt, dr = transform_error(rep.solution.X, e2h_20.scene.T_base_camera)
    assert dt < 2.0 and dr < 0.2
    ext = CameraExtrinsics.load(rep.result_path)  # the perception side's loader accepts it
    assert np.allclose(ext.T_base_camera, rep.solution.X)
    assert ext.n_samples == 20 and ext.setup == "eye-to-hand"
    assert ext.residuals.translation_mm == pytest.approx(rep.solution.translation_rms_mm)
    assert ext.camera_to_base(np.zeros(3)).shape == (3,)
    assert "T_tcp_board" in ext.extra
    doc = json.loads(rep.solution_path.read_text())
    assert doc["n_samples"] == 20 and len(doc["candidates"]) == 8
    # re-solving again writes a new solution file and never touches the recorded data
    before = (path / "manifest.jsonl").read_bytes()
    rep2 = solve_session(path)
    assert rep2.solution_path != rep.solution_path
    assert (path / "manifest.jsonl").read_bytes() == before
    assert np.allclose(rep2.solution.X, rep.solution.X)


def test_images_without_matching_pose_are_named_and_not_used(tmp_path, e2h_20):
    path = _session_from(tmp_path, e2h_20, skip_pose={4, 9}, skip_image={12})
    msgs: list[str] = []
    rep = solve_session(path, progress=msgs.append)
    assert rep.collected.excluded[4] == "image images/000004.png has no matching robot pose"
    assert rep.collected.excluded[9].startswith("image images/000009.png has no matching")
    assert rep.collected.excluded[12] == "robot pose without an image"
    assert any("sample 4: image images/000004.png has no matching robot pose" in m for m in msgs)
    assert sorted(rep.solution.used_ids) == [i for i in range(1, 21) if i not in (4, 9, 12)]
    dt, dr = transform_error(rep.solution.X, e2h_20.scene.T_base_camera)
    assert dt < 2.5 and dr < 0.25


def test_too_few_paired_samples_is_an_error_naming_the_unpaired(tmp_path, e2h_20):
    path = _session_from(tmp_path, e2h_20, n=8, skip_pose={1, 2, 3, 4})
    with pytest.raises(CalibrationError, match=r"too few samples: 4 usable.*1: image "
                                               r"images/000001.png has no matching robot pose"):
        solve_session(path)


def test_board_never_detected(tmp_path, e2h_20):
    sc = e2h_20.scene
    s = Session.create(tmp_path / "s", sc.setup, sc.board, sc.serial, sc.intrinsics)
    for k in range(8):
        sid = s.new_id()
        s.add_image(sid, np.full((720, 1280), 90 + k, np.uint8), 0.0)
        s.add_pose(sid, T_to_pose(e2h_20.reported[k]), "calib", 0.0)
    s.close()
    with pytest.raises(CalibrationError, match=r"board was not detected in any of the 8 images"
                                               r".*7x5 ChArUco board, DICT_4X4_50, 45.0 mm"):
        solve_session(tmp_path / "s")


def test_manifest_errors_name_file_line_and_field(tmp_path, e2h_20):
    path = _session_from(tmp_path, e2h_20, n=3)
    mf = path / "manifest.jsonl"
    good = mf.read_text()
    # an interrupted last write is reported and skipped
    mf.write_text(good + '{"type": "pose", "id": 4, "tcp')
    data = load_session(path)
    assert "incomplete last line ignored" in data.warnings[0] and 4 not in data.poses
    # a broken line in the middle is an error with its line number
    lines = good.splitlines()
    lines.insert(2, "{broken")
    mf.write_text("\n".join(lines) + "\n")
    with pytest.raises(SessionError, match=r"manifest.jsonl:3: \(json\): not valid JSON"):
        load_session(path)
    lines = good.splitlines()
    rec = json.loads(lines[2])
    assert rec["type"] in ("pose", "image")
    bad = {"type": "pose", "id": 7, "role": "calib", "tcp_pose": [0.1, 0.2, 0.3]}
    mf.write_text(good + json.dumps(bad) + "\n")
    with pytest.raises(SessionError, match=r"manifest.jsonl:8: tcp_pose: expected 6 numbers"):
        load_session(path)
    mf.write_text(good + json.dumps({**bad, "tcp_pose": [0] * 6, "role": "test"}) + "\n")
    with pytest.raises(SessionError, match=r":8: role: expected one of"):
        load_session(path)
    mf.write_text(good)
    # an image changed after recording is detected
    (path / "images/000002.png").write_bytes((path / "images/000001.png").read_bytes())
    with pytest.raises(SessionError, match=r"000002.png: image of sample 2 does not match"):
        read_image(load_session(path), load_session(path).images[2])
    with pytest.raises(SessionError, match="a session already exists here"):
        Session.create(path, "eye-to-hand", e2h_20.scene.board, "", e2h_20.scene.intrinsics)
    with pytest.raises(SessionError, match=r"no such file \(is .* a calibration session"):
        load_session(tmp_path / "nothing")


# --------------------------------------------------------------------------- runner


def _rig(tmp_path, seed=0):
    sc = eye_to_hand_scene()
    box = SafeBox(sc.safe_box_min_m, sc.safe_box_max_m)
    c = (np.asarray(box.min_m) + np.asarray(box.max_m)) / 2
    arm = SimArm(T_to_pose(make_T(look_rotation(np.asarray(sc.aim_at_m) - c, [0, 0, 1]), c)))
    arm.connect()
    cam = SyntheticCamera(sc, arm, seed=seed, noise=NOISE, robot_pose_noise_mm=0.2,
                          robot_pose_noise_deg=0.02)
    session = Session.create(tmp_path / "run", sc.setup, sc.board, cam.serial, cam.intrinsics)
    acq = Acquisition(arm, cam, arm.clock, session, box,
                      MotionSettings(speed_mps=0.25, accel_mps2=1.0, settle_s=0.2),
                      BoardDetector(sc.board, sc.intrinsics), say=lambda m: None)
    return sc, box, arm, cam, session, acq


def _targets(sc, box, arm, n, seed=0):
    poses = generate_poses(box, n, sc.aim_at_m, [0, 0, 1], seed=seed)
    order = order_poses(poses, arm.read_latest().tcp_pose)
    return [(poses[i], "holdout" if k % 5 == 4 else "calib") for k, i in enumerate(order)]


def test_auto_run_with_sim_arm_records_everything_and_solves(tmp_path):
    sc, box, arm, cam, session, acq = _rig(tmp_path)
    targets = _targets(sc, box, arm, 25)
    asked = []
    summary = acq.run_auto(targets, lambda text: asked.append(text) or True)
    session.close()
    assert len(asked) == 1 and "25 poses inside the safe box" in asked[0]
    assert len(summary.taken) == 25 and summary.detected == 25
    data = load_session(session.path)
    assert len(data.poses) == len(data.images) == 25
    assert sum(p.role == "holdout" for p in data.poses.values()) == 5
    # each recorded pose is where the arm was when its image was taken
    for k, sid in enumerate(sorted(data.poses)):
        assert np.allclose(data.poses[sid].tcp_pose, T_to_pose(cam.truth_log[k]
                                                                .T_base_flange_reported))
    rep = solve_session(session.path)
    assert rep.solution.n_samples == 20  # the 5 held out are not used
    dt, dr = transform_error(rep.solution.X, sc.T_base_camera)
    assert dt < 2.0 and dr < 0.2


def test_no_motion_without_confirmation(tmp_path):
    sc, box, arm, cam, session, acq = _rig(tmp_path)
    start = arm.read_latest().tcp_pose.copy()
    out = acq.run_auto(_targets(sc, box, arm, 5), lambda text: False)
    assert "did not move" in out.aborted and not out.taken
    assert np.allclose(arm.read_latest().tcp_pose, start) and arm.t_s == 0.0
    assert load_session(session.path).poses == {}


def test_refuses_to_start_outside_the_safe_box(tmp_path):
    sc, box, arm, cam, session, acq = _rig(tmp_path)
    arm.T[:3, 3] = [0.2, 0.0, 0.9]
    with pytest.raises(AcquisitionError, match=r"outside the safe box .*: jog the robot into"):
        acq.run_auto(_targets(sc, box, arm, 5), lambda text: True)
    assert arm.t_s == 0.0  # never moved


def test_unreachable_pose_is_skipped_and_protective_stop_ends_the_run(tmp_path):
    sc, box, arm, cam, session, acq = _rig(tmp_path)
    arm.reach_m = 0.70  # part of the box is now out of reach
    targets = _targets(sc, box, arm, 10)
    out = acq.run_auto(targets, lambda text: True)
    assert out.skipped and all("out of reach" in why for why in out.skipped.values())
    assert len(out.taken) + len(out.skipped) == 10
    data = load_session(session.path)
    assert set(data.skips) == set(out.skipped)

    class StopAfter:
        def __init__(self, arm, n):
            self.arm, self.n = arm, n

        def __call__(self):
            self.n -= 1
            if self.n == 0:
                self.arm.protective_stop = True

    arm.reach_m = 0.85
    trip = StopAfter(arm, 40)
    orig = arm.step

    def step():
        trip()
        orig()

    arm.step = step
    with pytest.raises(AcquisitionError, match="protective stop during the calibration motion"):
        acq.run_auto(_targets(sc, box, arm, 5, seed=1), lambda text: True)


def test_sample_refused_when_the_robot_moves_during_capture(tmp_path):
    sc, box, arm, cam, session, acq = _rig(tmp_path)

    class SlowCamera:
        """A camera whose exposure takes 0.1 s of the arm's time."""

        serial, intrinsics = cam.serial, cam.intrinsics

        def capture(self):
            arm.clock.sleep_until(arm.t_s + 0.1)
            return cam.capture()

    acq.camera = SlowCamera()
    p = arm.read_latest().tcp_pose.copy()
    p[0] += 0.05
    arm.move_l(p, 0.05, 1.0)
    sid, ok = acq.take_sample("calib")
    assert not ok
    data = load_session(session.path)
    assert "robot moved during the capture" in data.skips[sid] and sid not in data.images


def test_manual_mode_samples_on_button_presses(tmp_path):
    sc, box, arm, cam, session, acq = _rig(tmp_path)
    keys = KeyboardButtons({" ": "calib:sample", "q": "calib:finish"}, arm.clock.now_s,
                           stream=io.StringIO("  x q  "))
    keys.connect()
    try:
        out = acq.run_manual(keys, "calib:sample", "calib:finish", timeout_s=5.0)
    finally:
        keys.disconnect()
    assert len(out.taken) == 3 and not out.aborted  # "x" is no button; after "q" nothing
    data = load_session(session.path)
    assert sorted(data.images) == out.taken


def _sim_cell_rig(tmp_path, name):
    """The simulated cell's robot, jogged into the scene's safe box with the board facing the
    camera (what the integrator does before starting), and the synthetic camera."""
    from runtime.config import load_scenario
    from sim_backends.cell import SimCell

    cell = SimCell(load_scenario("paper-real-calm"), seed=0, joint_model=False)
    robot = cell.robot
    robot.connect()
    sc = eye_to_hand_scene()
    box = SafeBox(sc.safe_box_min_m, sc.safe_box_max_m)
    c = (np.asarray(box.min_m) + np.asarray(box.max_m)) / 2
    start = T_to_pose(make_T(look_rotation(np.asarray(sc.aim_at_m) - c, [0, 0, 1]), c))
    robot.move_l(start, 0.2, 1.0)
    cell.clock.sleep_until(cell.t_s + 10.0)
    assert np.allclose(robot.read_latest().tcp_pose, start, atol=1e-6)
    cam = SyntheticCamera(sc, robot, seed=3, noise=NOISE, robot_pose_noise_mm=0.2,
                          robot_pose_noise_deg=0.02)
    session = Session.create(tmp_path / name, sc.setup, sc.board, cam.serial, cam.intrinsics)
    acq = Acquisition(robot, cam, cell.clock, session, box,
                      MotionSettings(speed_mps=0.17, accel_mps2=0.8, settle_s=0.2),
                      BoardDetector(sc.board, sc.intrinsics), say=lambda m: None)
    return sc, box, robot, session, acq, start


def test_sim_cell_robot_calibrates(tmp_path):
    """The simulated cell's robot (what the UR emulator runs) in virtual time: 20 poses."""
    sc, box, robot, session, acq, start = _sim_cell_rig(tmp_path, "cell")
    poses = generate_poses(box, 20, sc.aim_at_m, [0, 0, 1], seed=4)
    order = order_poses(poses, start)
    out = acq.run_auto([(poses[i], "calib") for i in order], lambda text: True)
    session.close()
    assert len(out.taken) == 20 and out.detected == 20
    rep = solve_session(session.path)
    dt, dr = transform_error(rep.solution.X, sc.T_base_camera)
    assert dt < 2.0 and dr < 0.2


def test_sim_cell_robot_pure_translations_give_no_transform(tmp_path):
    sc, box, robot, session, acq, start = _sim_cell_rig(tmp_path, "cell-t")
    poses = generate_poses(box, 8, sc.aim_at_m, [0, 0, 1], seed=2)
    targets = [(np.r_[p[:3], start[3:]], "calib") for p in poses]  # orientation kept
    out = acq.run_auto(targets, lambda text: True)
    session.close()
    assert len(out.taken) == 8 and out.detected == 8
    data = load_session(session.path)
    rots = np.array([p.tcp_pose[3:] for p in data.poses.values()])
    assert np.allclose(rots, rots[0], atol=1e-9)
    with pytest.raises(CalibrationError, match=r"degenerate poses.*pure translations"):
        solve_session(session.path)
