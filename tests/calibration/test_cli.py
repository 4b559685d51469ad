"""`hrc-cell calibrate` end to end: the command line with the simulated arm and the synthetic
camera (in-process), the real console script for the confirmation prompt, and the real ur_rtde
client against the UR controller emulator process."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.geometry import T_to_pose, look_rotation, make_T, transform_error
from calibration.session import load_session
from drivers.perception.extrinsics import CameraExtrinsics
from runtime.cli import main
from sim_backends.charuco_render import eye_to_hand_scene

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sim_session(tmp_path_factory):
    """One calibration run through the CLI: 12 poses + 3 held out, simulated arm."""
    d = tmp_path_factory.mktemp("cli") / "session"
    return d


def _run(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_calibrate_solve_verify_with_sim_arm(sim_session, capsys, tmp_path):
    d = sim_session
    rc, out, err = _run(["calibrate", "--robot", "sim", "--camera", "synthetic", "--yes",
                         "--session", str(d), "--poses", "12", "--holdout", "3"], capsys)
    assert rc == 0, err
    assert "[12/15]" in out and "15 samples taken (15 with the board)" in out
    assert "solved with 12 samples" in out and "verification on 3 holdout samples" in out
    assert "synthetic ground truth: error" in out
    ext = CameraExtrinsics.load(d / "camera_to_robot.json")
    dt, dr = transform_error(ext.T_base_camera, eye_to_hand_scene().T_base_camera)
    assert dt < 3.0 and dr < 0.3
    png = cv2.imread(str(d / "verify_overlay.png"))
    assert png is not None and png.shape[1] == 3 * 480
    data = load_session(d)
    assert len(data.images) == 15 and sum(p.role == "holdout" for p in data.poses.values()) == 3

    # offline re-solve of the saved session gives the same transform
    out_file = tmp_path / "again.json"
    rc, out, err = _run(["calibrate", "solve", str(d), "--output", str(out_file)], capsys)
    assert rc == 0, err
    assert re.search(r"sample \d+: 24 corners", out)
    again = CameraExtrinsics.load(out_file)
    assert np.allclose(again.T_base_camera, ext.T_base_camera, atol=1e-9)
    assert len(list((d / "solutions").glob("*.json"))) == 2

    # only some methods, JSON output
    rc, out, err = _run(["calibrate", "solve", str(d), "--methods", "tsai,park", "--json",
                         "--output", str(tmp_path / "tp.json")], capsys)
    assert rc == 0, err
    doc = json.loads(out.strip().splitlines()[-1])
    assert {c["name"] for c in doc["candidates"]} <= {"tsai", "park", "tsai+refine",
                                                      "park+refine"}

    # verify on the held-out samples, then with a limit that cannot be met
    rc, out, err = _run(["calibrate", "verify", "--from-session", str(d), "--overlay",
                         str(tmp_path / "v.png")], capsys)
    assert rc == 0, err
    assert "verification on 3 holdout samples" in out and " RMS " in out
    assert "mm" in out and "deg" in out and (tmp_path / "v.png").exists()
    rc, out, err = _run(["calibrate", "verify", "--from-session", str(d), "--all-samples",
                         "--json", "--max-translation-mm", "0.0001"], capsys)
    assert rc == 3 and "FAILED: translation" in err
    rep = json.loads(out.strip().splitlines()[-1])
    assert rep["n_samples"] == 15 and rep["translation_rms_mm"] > 0


def test_verify_live_on_new_poses(sim_session, capsys, tmp_path):
    result = sim_session / "camera_to_robot.json"
    if not result.exists():  # the module's first test makes it; run it alone too
        assert main(["calibrate", "--robot", "sim", "--camera", "synthetic", "--yes",
                     "--session", str(sim_session), "--poses", "12", "--holdout", "0"]) == 0
        capsys.readouterr()
    rc, out, err = _run(["calibrate", "verify", "--result", str(result), "--robot", "sim",
                         "--camera", "synthetic", "--yes", "--poses", "4", "--session",
                         str(tmp_path / "v")], capsys)
    assert rc == 0, err
    assert "verification on 4 holdout samples" in out
    rows = [ln for ln in out.splitlines() if ln.startswith(" RMS")]
    t_mm = float(rows[0].split()[1])
    assert t_mm < 5.0


def test_bad_inputs_give_clear_errors(tmp_path, capsys):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('setup = "eye-to-hand"\n[safe_box]\nmin_m = [0.3, 0.0]\nmax_m = [1, 1, 1]\n')
    rc, out, err = _run(["calibrate", "--config", str(cfg)], capsys)
    assert rc == 1 and f"{cfg}: safe_box.min_m: expected [x, y, z]" in err
    cfg.write_text('[board]\nsquares_x = 7\nmarker_length_m = 0.09\n')
    rc, out, err = _run(["calibrate", "--config", str(cfg)], capsys)
    assert rc == 1 and "board.marker_length_m: must be smaller than square_length_m" in err
    cfg.write_text('[safe_box]\nmin_m = [0.3, -0.2, 0.2]\nmax_m = [0.6, 0.2, 0.5]\n'
                   '[motion]\nspeed_mps = 1.0\n')
    rc, out, err = _run(["calibrate", "--config", str(cfg)], capsys)
    assert rc == 1 and "motion.speed_mps: calibration moves are limited to 0.25 m/s" in err
    cfg.write_text('[safe_box]\nmin_m = [0.3, -0.2, 0.2]\nmax_m = [0.6, 0.2, 0.5]\n')
    rc, out, err = _run(["calibrate", "--config", str(cfg), "--camera", "synthetic"], capsys)
    assert rc == 1 and "robot.host: required for the ur backend" in err
    rc, out, err = _run(["calibrate", "verify", "--from-session", str(tmp_path)], capsys)
    assert rc == 1 and "manifest.jsonl: no such file" in err
    rc, out, err = _run(["calibrate", "solve", str(tmp_path / "nope")], capsys)
    assert rc == 1 and "no such file" in err


def test_board_png(tmp_path, capsys):
    rc, out, err = _run(["calibrate", "board", "--output", str(tmp_path / "b.png"), "--dpi",
                         "100"], capsys)
    assert rc == 0, err
    img = cv2.imread(str(tmp_path / "b.png"), cv2.IMREAD_GRAYSCALE)
    # 7x5 squares of 40 mm plus 20 mm margins at 100 dpi
    assert img.shape == (round(0.24 * 100 / 0.0254), round(0.32 * 100 / 0.0254))


def test_console_script_asks_before_moving(tmp_path):
    """The installed `hrc-cell` with stdin closed: no answer means no motion."""
    exe = Path(sys.executable).parent / "hrc-cell"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "runtime.cli"]
    p = subprocess.run(cmd + ["calibrate", "--robot", "sim", "--camera", "synthetic",
                              "--session", str(tmp_path / "s"), "--poses", "6"],
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120,
                       cwd=ROOT)
    assert p.returncode == 1, p.stderr
    assert "Start moving the robot? [y/N]" in p.stdout
    assert "not moving; pass --yes" in p.stdout
    data = load_session(tmp_path / "s")
    assert data.poses == {} and data.images == {}


# --------------------------------------------------------------------------- emulator


@pytest.mark.slow
def test_calibrate_against_the_ur_emulator(tmp_path):
    """The real ur_rtde client (URRobot) drives the emulator process through 12 + 3 poses,
    the synthetic camera renders the board where the emulated flange is."""
    from drivers.base import MotionState
    from drivers.ur import URRobot
    from sim_backends.ur_emulator.process import EmulatorProcess

    host = "127.0.5.21"
    sc = eye_to_hand_scene()
    c = (np.asarray(sc.safe_box_min_m) + np.asarray(sc.safe_box_max_m)) / 2
    start = T_to_pose(make_T(look_rotation(np.asarray(sc.aim_at_m) - c, [0, 0, 1]), c))
    cfg = tmp_path / "calib.toml"
    cfg.write_text(
        'setup = "eye-to-hand"\n'
        f'[safe_box]\nmin_m = {list(sc.safe_box_min_m)}\nmax_m = {list(sc.safe_box_max_m)}\n'
        f'[poses]\ncount = 12\nholdout = 3\nseed = 5\naim_at_m = {list(sc.aim_at_m)}\n'
        '[motion]\nspeed_mps = 0.25\naccel_mps2 = 1.0\nsettle_s = 0.2\n'
        f'[robot]\nbackend = "ur"\nhost = "{host}"\n[camera]\nbackend = "synthetic"\n')
    with EmulatorProcess(host=host, scenario="paper-real-calm", control_port=30121,
                         extra_args=["--human-position=-3,-3,0.25"]) as emu:
        # the integrator jogs the board in front of the camera first
        r = URRobot(host)
        r.connect()
        try:
            r.move_l(list(start), 0.25, 1.0)
            t_end = time.monotonic() + 30
            while r.motion_status().state is MotionState.MOVING and time.monotonic() < t_end:
                time.sleep(0.05)
            assert r.motion_status().state is MotionState.DONE
        finally:
            r.disconnect()
        exe = Path(sys.executable).parent / "hrc-cell"
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "runtime.cli"]
        p = subprocess.run(cmd + ["calibrate", "--config", str(cfg), "--yes", "--session",
                                  str(tmp_path / "s")],
                           capture_output=True, text=True, timeout=240, cwd=ROOT)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:] + emu.stderr_tail
        moves = [m for m in emu.control.motion_log() if m["command"] == "moveL"]
    assert "15 samples taken (15 with the board)" in p.stdout
    assert "verification on 3 holdout samples" in p.stdout
    assert len(moves) >= 15
    ext = CameraExtrinsics.load(tmp_path / "s" / "camera_to_robot.json")
    dt, dr = transform_error(ext.T_base_camera, sc.T_base_camera)
    assert dt < 3.0 and dr < 0.3, (dt, dr)
    # the poses recorded are the emulator's, read over RTDE, and differ in orientation
    data = load_session(tmp_path / "s")
    rots = np.array([p.tcp_pose[3:] for p in data.poses.values()])
    assert np.ptp(rots, axis=0).max() > 0.2


def test_manual_mode_from_the_keyboard(tmp_path):
    """Manual mode through the console script: each space takes a sample, q finishes. The
    simulated arm is not free-driven, so all samples share one pose: too few to solve."""
    exe = Path(sys.executable).parent / "hrc-cell"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "runtime.cli"]
    p = subprocess.run(cmd + ["calibrate", "--robot", "sim", "--camera", "synthetic", "--mode",
                              "manual", "--holdout", "0", "--session", str(tmp_path / "m")],
                       input="   q", capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert "manual mode: free-drive the robot" in p.stdout
    assert "3 samples taken (3 with the board)" in p.stdout
    assert p.returncode == 2 and "too few samples: 3 usable" in p.stderr
    assert len(load_session(tmp_path / "m").images) == 3


def test_verify_refuses_a_bad_result_file(sim_session, tmp_path, capsys):
    """Wrong shape, non-orthonormal rotation, missing field: a clear error naming the file
    and the field (the file format is drivers.perception.extrinsics)."""
    good = sim_session / "camera_to_robot.json"
    if not good.exists():
        assert main(["calibrate", "--robot", "sim", "--camera", "synthetic", "--yes",
                     "--session", str(sim_session), "--poses", "12", "--holdout", "3"]) == 0
        capsys.readouterr()
    doc = json.loads(good.read_text())
    cases = []
    d = json.loads(json.dumps(doc))
    d["T_base_camera"] = d["T_base_camera"][:3]
    cases.append((d, "T_base_camera: expected a list of 4 rows, got 3"))
    d = json.loads(json.dumps(doc))
    d["T_base_camera"][0][0] *= 1.5
    cases.append((d, "T_base_camera: rotation is not orthonormal"))
    d = json.loads(json.dumps(doc))
    del d["camera"]["intrinsics"]["fx"]
    cases.append((d, "camera.intrinsics.fx: missing"))
    for i, (d, msg) in enumerate(cases):
        bad = tmp_path / f"bad{i}.json"
        bad.write_text(json.dumps(d))
        rc, out, err = _run(["calibrate", "verify", "--from-session", str(sim_session),
                             "--result", str(bad)], capsys)
        assert rc == 1 and f"{bad}: {msg}" in err, err
