"""Benchmark: recording playback -> MediaPipe pose -> centroid in the robot frame, at 640x480.

Writes a synthetic 640x480 recording of a walking person (not timed), then:

1. **frame by frame** (every frame, in order, as fast as possible; decoding and alignment of
   the next frames overlap with pose estimation): ``fps``, ``pose_ms_p50/p99`` (MediaPipe
   alone), and the accuracy against the ground truth (``error_m_mean``/``max``);
2. **real time** (a recording written at 30 fps, played in real time through the threaded
   tracker, as with a live camera): ``latency_ms_p50/p99`` from a frame reaching this process
   (before depth alignment) to its estimate, and ``realtime_processed_fraction`` = frames
   turned into estimates / frames recorded (the rest were skipped to stay current);
3. ``peak_rss_mb`` of the process, and ``cpu_ms_per_frame`` (process CPU time, all threads,
   per frame of the frame-by-frame run): on a machine shared with other work the wall-clock
   figures drop, this one does not; the 1-minute load average before and after is printed so
   a reader can tell. Keeping up with 30 fps on 2 cores needs cpu_ms_per_frame < ~66 and the
   longest sequential stage (MediaPipe, ``pose_ms``) < 33.

Prints progress, then ONE JSON object as the last line of stdout.

    .venv/bin/python bench/perception.py [--frames 300] [--width 640 --height 480]
                                         [--realtime-frames 150] [--smoke]

``--smoke`` (tests/bench: the code path, not the figures): 12 frames frame by frame and a 24
frame real-time recording, the real MediaPipe model at 640x480.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.perception.pose import MediaPipePoseEstimator  # noqa: E402
from drivers.perception.tracker import CameraHumanTracker, TrackerConfig  # noqa: E402
from drivers.realsense.camera import PlaybackCameraConfig, make_camera_from_config  # noqa: E402
from sim_backends.synthetic_camera import (  # noqa: E402
    SyntheticCameraSpec,
    scene_frames,
    write_recording,
)

SMOKE_KEYS = ("fps", "latency_ms_p50", "latency_ms_p99", "pose_ms_p50", "pose_ms_p99",
              "peak_rss_mb", "cpu_ms_per_frame", "frames", "error_m_mean", "ok_fraction",
              "realtime_processed_fraction")


def frame_by_frame(truth, cfg: TrackerConfig) -> dict:
    cam = make_camera_from_config(PlaybackCameraConfig(path=truth.path))
    tracker = CameraHumanTracker(cam, MediaPipePoseEstimator(cfg.pose), truth.extrinsics, cfg)
    by_n = truth.by_frame_number()
    pose, errs = [], []
    n = 0
    with tracker:
        tracker.read_latest()  # warm-up: first frame (model initialisation)
        t0 = time.perf_counter()
        c0 = os.times()
        while True:
            est = tracker.read_latest()
            if tracker.finished or tracker.error is not None:
                break
            n += 1
            pose.append(tracker.last.pose_ms)
            ft = by_n.get(est.frame_index)
            if ft is not None and ft.people and est.ok:
                errs.append(np.linalg.norm(est.position_m - ft.people[0].torso_centre_base_m))
        dt = time.perf_counter() - t0
        c1 = os.times()
    if tracker.error is not None:
        raise SystemExit(f"tracker failed: {tracker.error}")
    return {
        "frames": n,
        "fps": n / dt,
        "cpu_ms_per_frame": ((c1.user - c0.user) + (c1.system - c0.system)) * 1000.0 / n,
        "pose_ms_p50": float(np.percentile(pose, 50)),
        "pose_ms_p99": float(np.percentile(pose, 99)),
        "error_m_mean": float(np.mean(errs)) if errs else None,
        "error_m_max": float(np.max(errs)) if errs else None,
        "ok_fraction": len(errs) / max(1, sum(1 for f in truth.frames if f.people)),
    }


def real_time(truth, cfg: TrackerConfig) -> dict:
    cam_cfg = PlaybackCameraConfig(path=truth.path, real_time=True)
    cam = make_camera_from_config(cam_cfg)
    tracker = CameraHumanTracker(
        cam, MediaPipePoseEstimator(cfg.pose), truth.extrinsics,
        TrackerConfig(camera=cam_cfg, threaded=True),
    )  # fmt: skip
    with tracker:
        deadline = time.monotonic() + 120.0
        while not tracker.finished and tracker.error is None and time.monotonic() < deadline:
            time.sleep(0.05)
        processed = tracker.frames_processed
        lat = list(tracker.latency_ms_history)
    recorded = truth.frames[-1].frame_number + 1
    return {
        "realtime_frames_recorded": recorded,
        "realtime_frames_processed": processed,
        "realtime_processed_fraction": processed / recorded,
        "latency_ms_p50": float(np.percentile(lat, 50)),
        "latency_ms_p99": float(np.percentile(lat, 99)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--realtime-frames", type=int, default=150)
    ap.add_argument("--smoke", action="store_true", help="12 frames, 24 in real time")
    args = ap.parse_args()
    if args.smoke:
        args.frames, args.realtime_frames = 12, 24
    spec = SyntheticCameraSpec(width=args.width, height=args.height)
    cfg = TrackerConfig()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        truth = write_recording(Path(d) / "walk.db3", scene_frames("walk", args.frames), spec)
        print(f"wrote {args.frames} frames in {time.perf_counter() - t:.1f} s", flush=True)
        fbf = frame_by_frame(truth, cfg)
        print(f"frame by frame: {fbf['fps']:.1f} fps", flush=True)
        t = time.perf_counter()
        paced = write_recording(Path(d) / "paced.db3",
                                scene_frames("walk", args.realtime_frames), spec, pace=True)
        print(f"wrote paced recording in {time.perf_counter() - t:.1f} s", flush=True)
        rt = real_time(paced, cfg)
        print(f"real time: {rt['realtime_processed_fraction']:.2f} of frames processed",
              flush=True)
    out = {
        "width": args.width, "height": args.height,
        "fps": round(fbf["fps"], 2),
        "latency_ms_p50": round(rt["latency_ms_p50"], 2),
        "latency_ms_p99": round(rt["latency_ms_p99"], 2),
        "pose_ms_p50": round(fbf["pose_ms_p50"], 2),
        "pose_ms_p99": round(fbf["pose_ms_p99"], 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "cpu_ms_per_frame": round(fbf["cpu_ms_per_frame"], 2),
        "cpu_cores": os.cpu_count(),
        "load_avg_1min_before": round(load_before, 2),
        "load_avg_1min_after": round(os.getloadavg()[0], 2),
        "frames": fbf["frames"],
        "error_m_mean": None if fbf["error_m_mean"] is None else round(fbf["error_m_mean"], 4),
        "error_m_max": None if fbf["error_m_max"] is None else round(fbf["error_m_max"], 4),
        "ok_fraction": round(fbf["ok_fraction"], 3),
        "realtime_processed_fraction": round(rt["realtime_processed_fraction"], 3),
        "realtime_frames_recorded": rt["realtime_frames_recorded"],
        "realtime_frames_processed": rt["realtime_frames_processed"],
    }  # fmt: skip
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
