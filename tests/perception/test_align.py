"""Depth aligned only where it is read (drivers/perception/align.PatchAlignedDepth), on frames
of a real recording played through pyrealsense2: against ``rs.align`` on the whole frame,
blocks aligned in one batch against the same blocks of the whole image, the batch the torso
measurement prefetches against plain slicing, and the tracker's estimates either way."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.base import TrackStatus
from drivers.perception.align import PatchAlignedDepth
from drivers.perception.centroid import TorsoConfig, _patches, measure_torso
from drivers.perception.depth import DepthSamplingConfig
from drivers.perception.pose import MediaPipePoseEstimator
from drivers.perception.tracker import CameraHumanTracker, TrackerConfig
from drivers.realsense.camera import playback
from sim_backends.synthetic_camera import RecordingTruth


def _frames(truth: RecordingTruth, alignment: str, n: int = 12) -> list:
    out = []
    with playback(truth.path, depth_alignment=alignment, prefetch_frames=0) as cam:
        for _ in range(n):
            out.append(cam.read())
    return out


@pytest.fixture(scope="module")
def pairs(walk_clip: RecordingTruth) -> list[tuple]:
    """(whole-frame rs.align frame, patch-aligned frame) of the same frames."""
    a = {f.frame_number: f for f in _frames(walk_clip, "frame")}
    b = {f.frame_number: f for f in _frames(walk_clip, "patches")}
    both = sorted(set(a) & set(b))  # playback may lose a lead-in frame
    assert len(both) >= 8
    return [(a[n], b[n]) for n in both]


def test_patch_alignment_matches_rs_align(pairs) -> None:
    for whole, patched in pairs:
        assert patched.depth is None and isinstance(patched.aligned_depth, PatchAlignedDepth)
        ref, got = whole.depth_m(), patched.aligned_depth.full()
        assert got.shape == ref.shape
        same = np.isclose(got, ref, atol=1e-6)
        assert same.mean() > 0.99, same.mean()  # the rest: occlusion edges (nearest wins)
        assert (ref > 0).sum() > 0.5 * ref.size  # there is depth to compare


def test_blocks_in_one_batch_are_the_blocks_of_the_whole_image(pairs) -> None:
    rng = np.random.default_rng(7)
    for _, patched in pairs:
        d = patched.aligned_depth
        full = d.full()
        H, W = d.shape
        boxes = []
        for _ in range(25):
            u0, v0 = int(rng.integers(0, W)), int(rng.integers(0, H))
            boxes.append((u0, min(W, u0 + int(rng.integers(1, 40))),
                          v0, min(H, v0 + int(rng.integers(1, 40)))))
        boxes += [(0, 5, 0, 5), (W - 3, W, H - 3, H), (10, 10, 4, 9), boxes[0]]  # edge, empty, dup
        for (u0, u1, v0, v1), blk in zip(boxes, d.blocks(boxes), strict=True):
            assert blk.shape == (v1 - v0, u1 - u0)
            np.testing.assert_array_equal(blk, full[v0:v1, u0:u1])
            np.testing.assert_array_equal(d.block(u0, u1, v0, v1), blk)


def test_prefetched_patches_are_read_without_aligning_again(pairs) -> None:
    """measure_torso prefetches every patch it reads in one pass (``_patches``): with them
    prefetched, it aligns nothing more, and its result is the one on the whole image."""
    est = MediaPipePoseEstimator(TrackerConfig().pose)
    cfg = TorsoConfig()
    try:
        checked = 0
        for _, patched in pairs:
            pose = est.estimate(patched.color)
            if pose is None:
                continue
            d = patched.aligned_depth
            full = d.full()
            fresh = PatchAlignedDepth(d.raw, d.scale, d.di, d.ci, d.R, d.t)
            dcfg = cfg.depth
            if cfg.patch_radius_frac is not None:
                r = max(2, int(round(cfg.patch_radius_frac * fresh.shape[1])))
                dcfg = DepthSamplingConfig(**{**dcfg.__dict__, "patch_radius_px": r})
            boxes = _patches(pose, fresh.shape, cfg, dcfg)
            fresh.prefetch(boxes)
            n = fresh.pixels_aligned
            assert boxes and n > 0
            m_patch = measure_torso(pose, fresh, patched.intrinsics, cfg=cfg)
            assert fresh.pixels_aligned == n  # every patch it read was prefetched
            m_full = measure_torso(pose, full, patched.intrinsics, cfg=cfg)
            assert m_patch.method == m_full.method
            if m_full.centroid_camera_m is not None:
                np.testing.assert_allclose(m_patch.centroid_camera_m, m_full.centroid_camera_m,
                                           atol=1e-6)
                checked += 1
        assert checked >= 3
    finally:
        est.close()


def test_the_tracker_gives_the_same_estimates_with_patches(walk_clip: RecordingTruth) -> None:
    def run(alignment: str) -> list:
        cfg = TrackerConfig(filter=None)
        tr = CameraHumanTracker(playback(walk_clip.path, depth_alignment=alignment),
                                MediaPipePoseEstimator(cfg.pose), walk_clip.extrinsics, cfg)
        out = []
        with tr:
            for _ in range(20):
                e = tr.read_latest()
                assert tr.error is None, tr.error
                out.append((e.frame_index, e.status, e.position_m))
        return out

    a = {n: (st, p) for n, st, p in run("frame")}
    b = {n: (st, p) for n, st, p in run("patches")}
    # playback may lose a lead-in frame (then the frame numbers differ): the frames in common
    both = [n for n in a if n in b and a[n][0] is TrackStatus.OK and b[n][0] is TrackStatus.OK]
    assert len(both) >= 10
    for n in both:
        assert np.linalg.norm(np.asarray(a[n][1]) - np.asarray(b[n][1])) < 0.01, n
