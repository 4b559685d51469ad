"""Benchmark: CPU per frame of the torso measurement on depth aligned where it is read.

    .venv/bin/python bench/centroid.py [--recording out/realtime_cell/round.db3] [--reps 20]
                                       [--frames 40] [--smoke]

Frames of a 640x480 recording (default: bench/realtime_cell.py's, made by it; else a short
one written here) played through pyrealsense2 with ``depth_alignment = "patches"``, one pose
per frame from MediaPipe (computed once, not timed); then, per frame and in one run,
``measure_torso`` (drivers/perception/centroid.py) on a fresh
:class:`drivers.perception.align.PatchAlignedDepth` two ways: ``prefetched`` (the tracker's
way: every patch it reads aligned in one vectorized pass) and ``one_by_one`` (each patch
aligned when it is sliced, as before the prefetch). CPU time (``time.process_time``), so the
figures depend little on the machine's load; JSON, last line. (``rs.align`` of the whole
frame, the camera's ``depth_alignment = "frame"``, is in bench/perception.py's figures.)
``--smoke`` (tests/bench: the code path, not the figures): a 20-frame recording written to a
temporary directory, 3 frames with a pose, 2 repetitions.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.perception.align import PatchAlignedDepth  # noqa: E402
from drivers.perception.centroid import TorsoConfig, measure_torso  # noqa: E402
from drivers.perception.pose import MediaPipePoseEstimator  # noqa: E402
from drivers.perception.tracker import TrackerConfig  # noqa: E402
from drivers.realsense.camera import playback  # noqa: E402

SMOKE_KEYS = ("frames", "prefetched_cpu_ms_per_frame", "one_by_one_cpu_ms_per_frame",
              "prefetched_over_one_by_one")


class _OneByOne:
    """The depth view without ``prefetch``: each slice is aligned when it is read."""

    def __init__(self, d: PatchAlignedDepth) -> None:
        self.d, self.shape, self.ndim = d, d.shape, 2

    def __getitem__(self, key):
        return self.d[key]


def _recording(path: str | None, smoke_dir: Path | None = None) -> Path:
    if path:
        return Path(path)
    cached = ROOT / "out" / "realtime_cell" / "round.db3"
    if cached.exists() and smoke_dir is None:
        return cached
    from sim_backends.synthetic_camera import SyntheticCameraSpec, eased_walk, write_recording

    out = (smoke_dir or ROOT / "out" / "bench-centroid") / "walk.db3"
    out.parent.mkdir(parents=True, exist_ok=True)
    n, still = (20, 2) if smoke_dir is not None else (60, 5)
    frames = eased_walk((-0.1, 0.65, 0.25), (0.3, -0.6, 0.28), n, still_frames=still)
    write_recording(out, frames, SyntheticCameraSpec(width=640, height=480), seed=4)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", help="a .db3 recording (default: see the docstring)")
    ap.add_argument("--frames", type=int, default=40, help="frames with a pose, taken 1 in 5")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--smoke", action="store_true",
                    help="a 20-frame recording of its own, 3 frames, 2 repetitions")
    a = ap.parse_args()
    tmp = tempfile.TemporaryDirectory() if a.smoke else None
    if tmp is not None:
        a.frames, a.reps = 3, 2
    rec = _recording(a.recording, None if tmp is None else Path(tmp.name))
    est = MediaPipePoseEstimator(TrackerConfig().pose)
    items = []
    with playback(rec, depth_alignment="patches", prefetch_frames=0) as cam:
        i = 0
        while len(items) < a.frames:
            try:
                f = cam.read()
            except Exception:  # noqa: BLE001 - the end of a short recording
                break
            i += 1
            if i % 5 or f.aligned_depth is None:
                continue
            pose = est.estimate(f.color)
            if pose is not None:
                items.append((f, pose))
    est.close()
    if not items:
        raise SystemExit(f"{rec}: no frame with a pose and patch-aligned depth")
    cfg = TorsoConfig()

    def fresh(f):
        d = f.aligned_depth
        return PatchAlignedDepth(d.raw, d.scale, d.di, d.ci, d.R, d.t)

    ways = {"prefetched": fresh, "one_by_one": lambda f: _OneByOne(fresh(f))}
    res: dict = {"recording": str(rec), "frames": len(items), "reps": a.reps,
                 "width": items[0][0].width, "height": items[0][0].height}
    for name, view in ways.items():
        t0 = time.process_time()
        for _ in range(a.reps):
            for f, pose in items:
                measure_torso(pose, view(f), f.intrinsics, cfg=cfg)
        res[f"{name}_cpu_ms_per_frame"] = round(
            1000.0 * (time.process_time() - t0) / (a.reps * len(items)), 3)
    res["prefetched_over_one_by_one"] = round(
        res["prefetched_cpu_ms_per_frame"] / res["one_by_one_cpu_ms_per_frame"], 3)
    if tmp is not None:
        tmp.cleanup()
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
