"""``hrc-cell calibrate``: take samples, solve, verify, print the board.

    hrc-cell calibrate --config calib.toml              # move through generated poses, solve
    hrc-cell calibrate --config calib.toml --mode manual  # free-drive + button per sample
    hrc-cell calibrate solve SESSION_DIR                # re-solve a saved session offline
    hrc-cell calibrate verify --result R.json --session SESSION_DIR   # held-out errors + PNG
    hrc-cell calibrate verify --result R.json --config calib.toml     # new poses, live
    hrc-cell calibrate board --output board.png         # the board to print

A demo that needs no hardware: ``hrc-cell calibrate --robot sim --camera synthetic --yes``
(a simulated 6-DoF arm and the synthetic ChArUco camera, ground truth printed at the end).
Exit codes: 0 done, 1 bad input, 2 the data could not give a transform (the session is kept),
3 verify found errors above the given limits, 130 interrupted.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
from pathlib import Path
from typing import Any

DEFAULT_SESSIONS = Path("calibration-sessions")


def _add_acquire_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("acquisition")
    g.add_argument("--config", help="calibration TOML (board, safe box, poses, robot, camera)")
    g.add_argument("--setup", choices=("eye-to-hand", "eye-in-hand"), help="override setup")
    g.add_argument("--mode", choices=("auto", "manual"), help="override mode")
    g.add_argument("--robot", choices=("ur", "sim"), help="robot backend (override)")
    g.add_argument("--host", help="robot controller address (ur backend)")
    g.add_argument("--camera", choices=("realsense", "synthetic"), help="camera backend")
    g.add_argument("--serial", help="RealSense serial number")
    g.add_argument("--poses", type=int, help="number of poses (override poses.count)")
    g.add_argument("--holdout", type=int, help="extra held-out poses for verify")
    g.add_argument("--seed", type=int, help="pose generator seed")
    g.add_argument("--session", help="session directory (default: "
                   f"{DEFAULT_SESSIONS}/<date-time>)")
    g.add_argument("--resume", action="store_true", help="add samples to an existing session")
    g.add_argument("--yes", action="store_true",
                   help="do not ask for confirmation before the first motion")
    g.add_argument("--output", help="result file (default SESSION/camera_to_robot.json)")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate", help="camera-to-robot calibration (ChArUco board, hand-eye)",
        description="Move the robot through poses (or take samples while free-driving), "
                    "record every image and pose, and solve the camera-to-robot transform.")
    _add_acquire_args(p)
    p.set_defaults(func=cmd_calibrate)
    cs = p.add_subparsers(dest="calibrate_command", metavar="SUBCOMMAND")

    s = cs.add_parser("solve", help="solve a saved session offline")
    s.add_argument("session_dir", metavar="SESSION_DIR")
    s.add_argument("--output", help="result file (default SESSION_DIR/camera_to_robot.json)")
    s.add_argument("--methods", help="comma-separated subset of hand-eye methods")
    s.add_argument("--min-samples", type=int, default=None)
    s.add_argument("--no-outlier-rejection", action="store_true")
    s.add_argument("--include-holdout", action="store_true",
                   help="also use the held-out samples (then verify has none)")
    s.add_argument("--json", action="store_true", help="print the solution as JSON")
    s.set_defaults(func=cmd_solve)

    v = cs.add_parser("verify", help="errors on held-out poses, in mm and degrees, and a PNG")
    v.add_argument("--result", help="result file to check (default SESSION/camera_to_robot.json)")
    v.add_argument("--from-session", dest="from_session", metavar="SESSION_DIR",
                   help="use the held-out samples of this saved session (no robot motion)")
    v.add_argument("--all-samples", action="store_true",
                   help="use every sample of the session, not only the held-out ones")
    v.add_argument("--overlay", help="PNG to write (default next to the session)")
    v.add_argument("--max-translation-mm", type=float, default=None)
    v.add_argument("--max-rotation-deg", type=float, default=None)
    v.add_argument("--json", action="store_true", help="print the report as JSON")
    _add_acquire_args(v)
    v.set_defaults(func=cmd_verify)

    b = cs.add_parser("board", help="write the ChArUco board as a PNG to print")
    b.add_argument("--config", help="calibration TOML with a [board] table")
    b.add_argument("--output", required=True)
    b.add_argument("--dpi", type=int, default=300)
    b.set_defaults(func=cmd_board)


# --------------------------------------------------------------------------- helpers


def _err(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 1


def _load_cfg(args: argparse.Namespace):
    from calibration.config import CalibConfig, load_config

    cfg = load_config(args.config) if getattr(args, "config", None) else CalibConfig()
    from dataclasses import replace

    if args.setup:
        cfg.setup = args.setup
    if args.mode:
        cfg.mode = args.mode
    if args.robot:
        cfg.robot_backend = args.robot
    if args.host:
        cfg.robot_host = args.host
    if args.camera:
        cfg.camera_backend = args.camera
    if args.serial is not None:
        cfg.camera_serial = args.serial
    if args.poses is not None:
        cfg.plan = replace(cfg.plan, count=args.poses)
    if args.holdout is not None:
        cfg.plan = replace(cfg.plan, holdout=args.holdout)
    if args.seed is not None:
        cfg.plan = replace(cfg.plan, seed=args.seed)
    return cfg


class _Rig:
    """Robot, clock, camera, board, box and aim point built from the config."""

    def __init__(self, cfg) -> None:
        import numpy as np

        from calibration.board import BoardSpec
        from drivers.base import WallClock

        self.cfg = cfg
        self.scene = None
        self.robot = None
        self.camera = None
        self.clock = WallClock()
        self.board = cfg.board
        self.box = cfg.safe_box
        self.aim = cfg.aim_at_m
        self._closers: list = []
        if cfg.camera_backend == "synthetic":
            from sim_backends.charuco_render import eye_in_hand_scene, eye_to_hand_scene

            self.scene = (eye_to_hand_scene(cfg.board) if cfg.setup == "eye-to-hand"
                          else eye_in_hand_scene(cfg.board))
            self.board = self.scene.board
            if self.box is None:
                from calibration.poses import SafeBox

                self.box = SafeBox(self.scene.safe_box_min_m, self.scene.safe_box_max_m)
            if self.aim is None:
                self.aim = self.scene.aim_at_m
        if self.board is None:
            self.board = BoardSpec()
            print(f"warning: no [board] in the config; assuming the default board "
                  f"({self.board.squares_x}x{self.board.squares_y}, {self.board.dictionary}, "
                  f"{self.board.square_length_m * 1000:.0f} mm squares)", file=sys.stderr)
        if cfg.robot_backend == "sim":
            from calibration.geometry import T_to_pose, look_rotation, make_T
            from sim_backends.charuco_render import SimArm

            if self.box is None:
                raise ValueError("a [safe_box] is needed (or the synthetic camera's scene)")
            c = (np.asarray(self.box.min_m) + np.asarray(self.box.max_m)) / 2.0
            z = np.asarray(self.aim if self.aim is not None else c + [1.0, 0, 0]) - c
            start = T_to_pose(make_T(look_rotation(z, [0.0, 0.0, 1.0]
                                                   if cfg.setup == "eye-to-hand"
                                                   else [1.0, 0.0, 0.0]), c))
            self.robot = SimArm(start)
            self.clock = self.robot.clock
        else:
            if self.box is None:
                raise ValueError(f"{cfg.source}: safe_box: required with a real robot (the "
                                 "TCP positions the calibration may visit)")
            if not cfg.robot_host:
                raise ValueError(f"{cfg.source}: robot.host: required for the ur backend "
                                 "(or pass --host)")
            self.robot = _make_ur_robot(cfg.robot_host)
        self.robot.connect()
        self._closers.append(self.robot.disconnect)
        if cfg.camera_backend == "synthetic":
            from sim_backends.charuco_render import RenderNoise, SyntheticCamera

            s = cfg.synthetic
            self.camera = SyntheticCamera(
                self.scene, self.robot, seed=s.seed,
                noise=RenderNoise(s.corner_noise_px, s.blur_sigma_px, s.pixel_noise,
                                  (0.85, 1.0)),
                robot_pose_noise_mm=s.robot_pose_noise_mm,
                robot_pose_noise_deg=s.robot_pose_noise_deg)
        else:
            from calibration.camera import RealSenseColor

            self.camera = RealSenseColor(cfg.camera_serial, cfg.camera_size[0],
                                         cfg.camera_size[1], cfg.camera_fps)
            self._closers.append(self.camera.close)

    def close(self) -> None:
        for c in reversed(self._closers):
            try:
                c()
            except Exception as e:  # noqa: BLE001 - report and keep closing the rest
                print(f"warning: while closing: {e}", file=sys.stderr)
        self._closers.clear()


def _make_ur_robot(host: str):
    """The UR5e (or the emulator) through the UR driver."""
    from drivers.ur import URRobot

    return URRobot(host)


def _confirm(yes: bool):
    def ask(text: str) -> bool:
        print(text)
        if yes:
            print("(--yes given: starting)")
            return True
        try:
            answer = input("Start moving the robot? [y/N] ")
        except EOFError:
            print("\nno answer (stdin closed): not moving; pass --yes to skip this question")
            return False
        return answer.strip().lower() in ("y", "yes")
    return ask


def _plan_targets(cfg, rig, start_pose, seed_offset: int = 0, count: int | None = None,
                  holdout: int | None = None):
    import numpy as np

    from calibration.geometry import pose_to_T
    from calibration.poses import generate_poses, order_poses

    n_cal = cfg.plan.count if count is None else count
    n_hold = cfg.plan.holdout if holdout is None else holdout
    T0 = pose_to_T(start_pose)
    aim = rig.aim
    if aim is None:  # aim where the tool points now, 1 m out
        aim = tuple(T0[:3, 3] + T0[:3, 2] * 1.0)
        print(f"poses.aim_at_m not set: aiming at {np.round(aim, 3).tolist()} (1 m along the "
              "current tool z axis)")
    seed = cfg.plan.seed + seed_offset
    poses = generate_poses(rig.box, n_cal + n_hold, aim, T0[:3, 0], seed=seed,
                           min_tilt_deg=cfg.plan.min_tilt_deg, max_tilt_deg=cfg.plan.max_tilt_deg,
                           max_roll_deg=cfg.plan.max_roll_deg)
    rng = np.random.default_rng(seed + 7919)
    hold = set(rng.choice(len(poses), size=n_hold, replace=False).tolist()) if n_hold else set()
    order = order_poses(poses, start_pose)
    return [(poses[i], "holdout" if i in hold else "calib") for i in order]


def _open_session(args, rig, cfg, mode: str, prefix: str = ""):
    from calibration.session import Session

    if args.session:
        path = Path(args.session)
    else:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = DEFAULT_SESSIONS / f"{prefix}{stamp}"
    if args.resume:
        session, data = Session.resume(path)
        if data.setup != cfg.setup:
            raise ValueError(f"{path}: the session is {data.setup}, the config says {cfg.setup}")
        return session
    extra = {"robot": {"backend": cfg.robot_backend, "host": cfg.robot_host},
             "plan": {"count": cfg.plan.count, "holdout": cfg.plan.holdout,
                      "seed": cfg.plan.seed, "safe_box": {"min_m": list(rig.box.min_m),
                                                          "max_m": list(rig.box.max_m)}},
             "config": cfg.source}
    return Session.create(path, cfg.setup, rig.board, rig.camera.serial, rig.camera.intrinsics,
                          mode, extra)


def _acquire(args, cfg, rig, session, seed_offset: int = 0, count=None, holdout=None,
             role_override: str | None = None):
    from calibration.detect import BoardDetector
    from calibration.runner import Acquisition

    acq = Acquisition(rig.robot, rig.camera, rig.clock, session, rig.box, cfg.motion,
                      BoardDetector(rig.board, rig.camera.intrinsics))
    if cfg.mode == "manual":
        from drivers.buttons.keyboard import KeyboardButtons

        buttons = KeyboardButtons({cfg.sample_key: "calib:sample",
                                   cfg.finish_key: "calib:finish"}, rig.clock.now_s)
        sources = [buttons]
        if cfg.ur_digital_input >= 0:
            from drivers.buttons.ur_di import URDigitalInputButtons

            sources.append(URDigitalInputButtons(rig.robot, {cfg.ur_digital_input:
                                                             "calib:sample"}))
        from drivers.base import ButtonSource

        class _Both(ButtonSource):
            def connect(self) -> None:
                for s in sources:
                    s.connect()

            def disconnect(self) -> None:
                for s in sources:
                    s.disconnect()

            @property
            def is_connected(self) -> bool:
                return all(s.is_connected for s in sources)

            def poll(self):
                return sorted((e for s in sources for e in s.poll()), key=lambda e: e.t_s)

        both = _Both()
        both.connect()
        try:
            holdout_every = 5 if (cfg.plan.holdout if holdout is None else holdout) else 0
            return acq.run_manual(both, "calib:sample", "calib:finish",
                                  holdout_every=holdout_every if role_override is None else 1)
        finally:
            both.disconnect()
    start = acq.check_ready()
    targets = _plan_targets(cfg, rig, start.tcp_pose, seed_offset, count, holdout)
    if role_override:
        targets = [(p, role_override) for p, _ in targets]
    return acq.run_auto(targets, _confirm(args.yes))


def _print_solution(rep, scene=None) -> None:
    import numpy as np

    from calibration.geometry import transform_error

    sol = rep.solution
    print(f"solved with {sol.n_samples} samples ({sol.solve_s:.2f} s); method {sol.method}")
    print("  method          reproj_px  translation_mm  rotation_deg")
    for c in sol.candidates:
        if c.error:
            print(f"  {c.name:<14}  failed: {c.error}")
        else:
            print(f"  {c.name:<14}  {c.reproj_px:>9.3f}  {c.translation_mm:>14.2f}  "
                  f"{c.rotation_deg:>12.3f}")
    for sid, why in sorted(sol.rejected.items()):
        print(f"  rejected sample {sid}: {why}")
    np.set_printoptions(precision=5, suppress=True)
    print(f"T_{'base' if sol.setup == 'eye-to-hand' else 'tcp'}_camera =\n{sol.X}")
    print(f"residuals (RMS over samples): {sol.translation_rms_mm:.2f} mm, "
          f"{sol.rotation_rms_deg:.3f} deg, {sol.reproj_rms_px:.2f} px")
    print(f"expected error of the transform (jackknife): {sol.uncertainty_translation_mm:.2f} mm,"
          f" {sol.uncertainty_rotation_deg:.3f} deg; a point 2 m in front of the camera: "
          f"{sol.uncertainty_point_2m_mm:.2f} mm")
    for w in sol.warnings:
        print(f"warning: {w}")
    if scene is not None:
        dt, dr = transform_error(sol.X, scene.truth)
        print(f"synthetic ground truth: error {dt:.2f} mm, {dr:.3f} deg")
    print(f"result: {rep.result_path}\nsolution details: {rep.solution_path}")


# --------------------------------------------------------------------------- commands


def cmd_calibrate(args: argparse.Namespace) -> int:
    from calibration.board import BoardError
    from calibration.config import CalibConfigError
    from calibration.offline import solve_session
    from calibration.runner import AcquisitionError
    from calibration.session import SessionError
    from calibration.solver import CalibrationError

    try:
        cfg = _load_cfg(args)
    except (CalibConfigError, BoardError, ValueError) as e:
        return _err(str(e))
    try:
        rig = _Rig(cfg)
    except (ValueError, RuntimeError, OSError) as e:
        return _err(str(e))
    try:
        session = _open_session(args, rig, cfg, cfg.mode)
    except (SessionError, ValueError) as e:
        rig.close()
        return _err(str(e))
    print(f"session: {session.path}")
    try:
        summary = _acquire(args, cfg, rig, session)
    except AcquisitionError as e:
        print(f"error: {e}", file=sys.stderr)
        print(f"session kept: {session.path} (re-solve with `hrc-cell calibrate solve "
              f"{session.path}`)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; robot stopped. Session kept: {session.path} "
              "(add samples with --resume, or solve it)", file=sys.stderr)
        return 130
    finally:
        session.close()
        rig.close()
    if summary.aborted:
        print(summary.aborted)
        return 1
    print(f"{len(summary.taken)} samples taken ({summary.detected} with the board), "
          f"{len(summary.skipped)} skipped")
    try:
        rep = solve_session(session.path, cfg.solve, args.output, progress=lambda m: None)
    except (CalibrationError, SessionError) as e:
        print(f"error: {e}", file=sys.stderr)
        print(f"session kept: {session.path}", file=sys.stderr)
        return 2
    _print_solution(rep, rig.scene)
    from calibration.session import load_session

    data = load_session(session.path)
    if any(p.role == "holdout" for p in data.poses.values()):
        return _verify_and_print(rep.extrinsics, data, ("holdout",), None, args, None, None)
    return 0


def cmd_solve(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from calibration.offline import solve_session
    from calibration.session import SessionError
    from calibration.solver import CalibrationError, SolveOptions

    try:
        opts = SolveOptions()
        if args.methods:
            opts = replace(opts, methods=tuple(m.strip() for m in args.methods.split(",")))
        if args.min_samples is not None:
            opts = replace(opts, min_samples=args.min_samples)
        if args.no_outlier_rejection:
            opts = replace(opts, reject_outliers=False)
        opts.__post_init__()
    except ValueError as e:
        return _err(str(e))
    try:
        rep = solve_session(args.session_dir, opts, args.output, args.include_holdout,
                            progress=print)
    except SessionError as e:
        return _err(str(e))
    except CalibrationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rep.solution.to_dict(), default=float))
    else:
        _print_solution(rep)
    return 0


def _verify_and_print(result, data, roles, overlay, args, max_t, max_r) -> int:
    from calibration.solver import CalibrationError
    from calibration.verify import overlay_png, verify_session

    try:
        rep = verify_session(result, data, roles)
    except CalibrationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for w in rep.warnings:
        print(f"warning: {w}")
    for sid, why in sorted(rep.excluded.items()):
        print(f"  not used: sample {sid}: {why}")
    print(f"verification on {len(rep.residuals)} {'/'.join(roles)} samples of {data.path}:")
    print(rep.table())
    print(f"error: {rep.translation_rms_mm:.2f} mm, {rep.rotation_rms_deg:.3f} deg RMS "
          f"(calibration residuals: {result.residuals.translation_mm:.2f} mm, "
          f"{result.residuals.rotation_deg:.3f} deg)")
    png = Path(overlay) if overlay else data.path / "verify_overlay.png"
    if png.exists() and not overlay:
        png = data.path / f"verify_overlay-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}.png"
    overlay_png(png, data, rep)
    print(f"overlay: {png}")
    if getattr(args, "json", False):
        print(json.dumps(rep.to_dict(), default=float))
    bad = []
    if max_t is not None and rep.translation_rms_mm > max_t:
        bad.append(f"translation {rep.translation_rms_mm:.2f} mm > {max_t} mm")
    if max_r is not None and rep.rotation_rms_deg > max_r:
        bad.append(f"rotation {rep.rotation_rms_deg:.3f} deg > {max_r} deg")
    if bad:
        print("FAILED: " + "; ".join(bad), file=sys.stderr)
        return 3
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from calibration.board import BoardError
    from calibration.config import CalibConfigError
    from calibration.runner import AcquisitionError
    from calibration.session import SessionError, load_session
    from drivers.perception.extrinsics import CameraExtrinsics, ExtrinsicsError

    if args.from_session:
        try:
            data = load_session(args.from_session)
            res_path = args.result or str(Path(args.from_session) / "camera_to_robot.json")
            result = CameraExtrinsics.load(res_path)
        except (SessionError, ExtrinsicsError) as e:
            return _err(str(e))
        roles = ("calib", "holdout") if args.all_samples else ("holdout",)
        return _verify_and_print(result, data, roles, args.overlay, args,
                                 args.max_translation_mm, args.max_rotation_deg)
    if not args.result:
        return _err("verify needs --result FILE (with --config/--robot/--camera to take new "
                    "poses) or --from-session SESSION_DIR")
    try:
        result = CameraExtrinsics.load(args.result)
        cfg = _load_cfg(args)
        cfg.setup = result.setup
    except (ExtrinsicsError, CalibConfigError, BoardError, ValueError) as e:
        return _err(str(e))
    try:
        rig = _Rig(cfg)
    except (ValueError, RuntimeError, OSError) as e:
        return _err(str(e))
    try:
        session = _open_session(args, rig, cfg, cfg.mode, prefix="verify-")
    except (SessionError, ValueError) as e:
        rig.close()
        return _err(str(e))
    print(f"verification session: {session.path}")
    n = args.poses if args.poses is not None else 5
    try:
        summary = _acquire(args, cfg, rig, session, seed_offset=1000, count=0, holdout=n,
                           role_override="holdout")
    except AcquisitionError as e:
        return _err(f"{e} (session kept: {session.path})")
    except KeyboardInterrupt:
        print(f"\ninterrupted; robot stopped. Session kept: {session.path}", file=sys.stderr)
        return 130
    finally:
        session.close()
        rig.close()
    if summary.aborted:
        print(summary.aborted)
        return 1
    return _verify_and_print(result, load_session(session.path), ("holdout",), args.overlay,
                             args, args.max_translation_mm, args.max_rotation_deg)


def cmd_board(args: argparse.Namespace) -> int:
    import cv2

    from calibration.board import BoardError, BoardSpec
    from calibration.config import CalibConfigError, load_config

    try:
        board = (load_config(args.config).board if args.config else None) or BoardSpec()
    except (CalibConfigError, BoardError, ValueError) as e:
        return _err(str(e))
    ppm = args.dpi / 0.0254
    img = board.image(ppm, margin_m=board.square_length_m * 0.5)
    if not cv2.imwrite(args.output, img):
        return _err(f"{args.output}: could not write the PNG")
    w, h = board.size_m
    print(f"{args.output}: {board.squares_x}x{board.squares_y} {board.dictionary}, "
          f"{w * 1000:.0f} x {h * 1000:.0f} mm at {args.dpi} dpi; print at 100 % and measure "
          "a square")
    return 0
