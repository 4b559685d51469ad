"""`hrc-cell camera ...`: record from a live RealSense, inspect and play recordings, and print
the operator's centroid from a recording or a live camera.

- ``camera record OUT.db3 --seconds 10`` records colour + depth from a live D435i;
- ``camera info FILE`` checks a recording and prints what it holds;
- ``camera play FILE`` plays it frame by frame (or ``--real-time``) and prints each frame's
  number, timestamp, dropped frames and valid-depth fraction;
- ``camera track FILE --extrinsics camera_to_robot.json`` prints one JSON line per frame with
  the centroid in the robot base frame (``--live`` uses the camera instead of a file;
  ``--truth`` compares with a synthetic recording's ``.truth.json``).

Synthetic recordings for trying these: ``python -m sim_backends.synthetic_camera OUT.db3``.
Heavy imports (pyrealsense2, mediapipe) happen inside the commands.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def register(sub: argparse._SubParsersAction) -> None:
    cam = sub.add_parser("camera", help="RealSense recording, playback and human tracking")
    csub = cam.add_subparsers(dest="camera_command", metavar="ACTION")
    csub.required = True

    p = csub.add_parser("record", help="record colour + depth from a live RealSense to .db3")
    p.add_argument("out", help="output file (.db3)")
    p.add_argument("--seconds", type=float, required=True, help="how long to record")
    p.add_argument("--serial", default="", help="camera serial (default: the first found)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--auto-exposure-priority", action="store_true",
                   help="let auto-exposure lower the frame rate in dim light")  # fmt: skip
    p.set_defaults(func=cmd_record)

    p = csub.add_parser("info", help="check a recording and print what it holds")
    p.add_argument("recording")
    p.set_defaults(func=cmd_info)

    p = csub.add_parser("play", help="play a recording and print one line per frame")
    p.add_argument("recording")
    p.add_argument("--real-time", action="store_true", help="paced playback (may drop frames)")
    p.add_argument("--max-frames", type=int, default=0)
    p.set_defaults(func=cmd_play)

    p = csub.add_parser("track", help="print the operator's centroid per frame (JSON lines)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("recording", nargs="?", help="a .db3 / .bag recording")
    src.add_argument("--live", action="store_true", help="use the connected RealSense")
    p.add_argument("--extrinsics", help="camera-to-robot transform file (default: none: "
                   "positions in the camera frame, 'up' the image's up)")  # fmt: skip
    p.add_argument("--no-filter", action="store_true", help="raw per-frame centroids")
    p.add_argument("--truth", help="a synthetic recording's .truth.json: print the error")
    p.add_argument("--max-frames", type=int, default=0)
    p.add_argument("--seconds", type=float, default=0.0, help="--live: stop after this long")
    p.add_argument("--serial", default="")
    p.set_defaults(func=cmd_track)


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def cmd_record(args: argparse.Namespace) -> int:
    from drivers.realsense.camera import CameraError, RealSenseCameraConfig, make_camera_from_config

    cfg = RealSenseCameraConfig(
        serial=args.serial, width=args.width, height=args.height, fps=args.fps,
        auto_exposure_priority=args.auto_exposure_priority, record_to=args.out,
    )  # fmt: skip
    try:
        cam = make_camera_from_config(cfg)
        n = dropped = 0
        with cam:
            t_end = time.monotonic() + args.seconds
            while time.monotonic() < t_end:
                f = cam.read(timeout_s=cfg.timeout_s)
                n += 1
                dropped += f.dropped_frames
    except CameraError as e:
        return _fail(str(e))
    print(json.dumps({"recording": args.out, "frames": n, "dropped_frames": dropped,
                      "serial": cam.serial}))  # fmt: skip
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from drivers.realsense.camera import CameraError, EndOfRecording, playback
    from drivers.realsense.recording import inspect_recording

    try:
        info = inspect_recording(args.recording)
        with playback(args.recording) as cam:
            intr = cam.intrinsics
            serial = cam.serial
            try:
                first = cam.read()
                t0 = first.t_s
            except EndOfRecording:
                t0 = None
    except CameraError as e:
        return _fail(str(e))
    print(json.dumps({
        "recording": info.path, "kind": info.kind, "size_bytes": info.size_bytes,
        "color_frames": info.n_color_frames, "depth_frames": info.n_depth_frames,
        "last_frame_number": info.last_color_frame_number, "serial": serial,
        "color_intrinsics": intr.to_dict(), "first_t_s": t0,
    }, indent=1))  # fmt: skip
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    from drivers.realsense.camera import CameraError, EndOfRecording, playback

    n = dropped = 0
    try:
        with playback(args.recording, real_time=args.real_time) as cam:
            while not args.max_frames or n < args.max_frames:
                try:
                    f = cam.read()
                except EndOfRecording:
                    break
                n += 1
                dropped += f.dropped_frames
                valid = float((f.depth_m() > 0).mean()) if f.has_depth else 0.0
                print(json.dumps({"frame": f.frame_number, "t_s": round(f.t_s, 6),
                                  "dropped_frames": f.dropped_frames,
                                  "depth_valid_fraction": round(valid, 3)}))  # fmt: skip
    except CameraError as e:
        return _fail(str(e))
    print(json.dumps({"frames": n, "dropped_frames": dropped}))
    return 0


def cmd_track(args: argparse.Namespace) -> int:
    import numpy as np

    from drivers.base import DeviceError
    from drivers.perception.extrinsics import CameraExtrinsics, CameraIntrinsics, ExtrinsicsError
    from drivers.perception.filter import KalmanConfig
    from drivers.perception.pose import MediaPipePoseEstimator
    from drivers.perception.tracker import CameraHumanTracker, TrackerConfig
    from drivers.realsense.camera import (
        CameraError,
        PlaybackCameraConfig,
        RealSenseCameraConfig,
        make_camera_from_config,
    )

    try:
        if args.extrinsics:
            ext = CameraExtrinsics.load(args.extrinsics)
            frame_name, up, up_name = "base", None, "robot base +z (from the calibration)"
        else:
            # no calibration: positions in the camera frame, and "up" (for the shoulders-minus-
            # half-a-torso extrapolation) is the image's up, camera -y: the optical axis +z
            # that the identity transform would give is the viewing direction
            ext = CameraExtrinsics(np.eye(4), CameraIntrinsics(1, 1, 1.0, 1.0, 0.0, 0.0))
            frame_name, up, up_name = "camera", (0.0, -1.0, 0.0), "image up (camera -y)"
        truth = None
        if args.truth:
            with open(args.truth, encoding="utf-8") as fh:
                truth = {f["frame_number"]: f for f in json.load(fh)["frames"]}
        cam_cfg = (
            RealSenseCameraConfig(serial=args.serial) if args.live
            else PlaybackCameraConfig(path=args.recording)
        )  # fmt: skip
        cfg = TrackerConfig(camera=cam_cfg, filter=None if args.no_filter else KalmanConfig(),
                            threaded=False, up_camera=up)  # fmt: skip
        tracker = CameraHumanTracker(make_camera_from_config(cam_cfg),
                                     MediaPipePoseEstimator(cfg.pose), ext, cfg)  # fmt: skip
        counts = {"ok": 0, "no_person": 0, "stale": 0}
        errors = []
        n = 0
        t_start = time.perf_counter()
        t_end = time.monotonic() + args.seconds if args.seconds else None
        with tracker:
            while not args.max_frames or n < args.max_frames:
                if t_end is not None and time.monotonic() > t_end:
                    break
                est = tracker.read_latest()
                if tracker.error is not None:
                    return _fail(str(tracker.error))
                if tracker.finished:
                    break
                n += 1
                counts[est.status.value] += 1
                row = {"frame": est.frame_index, "t_s": round(est.t_s, 6),
                       "status": est.status.value, "frame_of_reference": frame_name,
                       "position_m": None if est.position_m is None
                       else [round(float(v), 4) for v in est.position_m],
                       "confidence": round(est.confidence, 3),
                       "dropped_frames": est.dropped_frames}  # fmt: skip
                ft = truth.get(est.frame_index) if truth else None
                if ft and ft["people"] and est.ok:
                    key = "torso_centre_base_m" if frame_name == "base" else "torso_centre_camera_m"
                    err = float(np.linalg.norm(est.position_m - np.array(ft["people"][0][key])))
                    row["error_m"] = round(err, 4)
                    errors.append(err)
                print(json.dumps(row), flush=True)
    except (CameraError, DeviceError, ExtrinsicsError, OSError, ValueError) as e:
        return _fail(str(e))
    dt = time.perf_counter() - t_start
    summary = {"frames": n, **counts, "fps": round(n / dt, 2) if dt > 0 else None,
               "frame_of_reference": frame_name, "up": up_name}
    if errors:
        summary["error_m_max"] = round(max(errors), 4)
        summary["error_m_mean"] = round(float(np.mean(errors)), 4)
    print(json.dumps(summary))
    return 0
