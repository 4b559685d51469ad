"""The human tracker end to end: synthetic recordings -> real pyrealsense2 playback -> the real
MediaPipe pose model -> torso centre -> robot base frame. No part is mocked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.base import DeviceError, TrackStatus
from drivers.perception.extrinsics import CameraExtrinsics
from drivers.perception.factory import make_tracker_from_config
from drivers.perception.pose import MediaPipePoseEstimator
from drivers.perception.tracker import CameraHumanTracker, TrackerConfig
from drivers.realsense.camera import PlaybackCameraConfig, playback
from sim_backends.synthetic_camera import (
    FrameSpec,
    Person,
    RecordingTruth,
    SyntheticCameraSpec,
    eased_walk,
    look_at,
    write_recording,
)

from .conftest import SMALL

TOL_M = 0.05


def _run(truth: RecordingTruth, **cfg_kw) -> list[tuple]:
    """(estimate, raw camera-frame centroid or None, frame truth) for every processed frame."""
    cfg = TrackerConfig(**cfg_kw)
    tracker = CameraHumanTracker(
        playback(truth.path), MediaPipePoseEstimator(cfg.pose), truth.extrinsics, cfg
    )
    by_n = truth.by_frame_number()
    out = []
    with tracker:
        while True:
            est = tracker.read_latest()
            assert tracker.error is None, tracker.error
            if tracker.finished:
                break
            m = tracker.last.measurement
            out.append((est, None if m is None else m.centroid_camera_m, by_n.get(est.frame_index)))
    return out


def _described(rows: list[tuple]) -> list[tuple]:
    return [r for r in rows if r[2] is not None]  # skip the recording's lead-in frames


def _check_path(truth: RecordingTruth, rows: list[tuple], camera_frame: bool) -> float:
    rows = _described(rows)
    assert [r[0].frame_index for r in rows] == [f.frame_number for f in truth.frames]
    worst = 0.0
    for est, cam, ft in rows:
        assert est.status is TrackStatus.OK, (est.frame_index, est)
        p = ft.people[0]
        err = np.linalg.norm(est.position_m - p.torso_centre_base_m)
        worst = max(worst, err)
        assert err < TOL_M, (est.frame_index, est.position_m, p.torso_centre_base_m)
        if camera_frame:
            assert np.linalg.norm(cam - p.torso_centre_camera_m) < TOL_M, est.frame_index
        assert 0.0 < est.confidence <= 1.0
        assert est.dropped_frames == 0
    return worst


def test_walk_tracked_frame_by_frame_in_camera_and_base_frames(walk_clip: RecordingTruth) -> None:
    T = walk_clip.extrinsics.T_base_camera
    assert not np.allclose(T[:3, :3], np.eye(3))  # camera and base frames really differ
    truth_path = np.array([f.people[0].torso_centre_base_m for f in walk_clip.frames])
    assert np.ptp(truth_path[:, 1]) > 1.2  # the person really walks across
    _check_path(walk_clip, _run(walk_clip, filter=None), camera_frame=True)  # raw centroids


def test_walk_tracked_with_the_filter(walk_clip: RecordingTruth) -> None:
    _check_path(walk_clip, _run(walk_clip), camera_frame=False)


def test_another_camera_pose_and_640x480(tmp_path: Path) -> None:
    """A camera beside the cell, tilted down, at the D435i's usual 640x480."""
    T = look_at([0.4, 2.4, 1.15], [0.2, 0.0, 0.95])
    frames = eased_walk((0.6, 0.2, 0.25), (-0.4, 0.5, 0.3), 20, still_frames=4)
    truth = write_recording(tmp_path / "side.db3", frames, SyntheticCameraSpec(), T, seed=5)
    assert all(p.bottom_edge_row_px >= 480 for f in truth.frames for p in f.people)
    _check_path(truth, _run(truth, filter=None), camera_frame=True)


def test_no_person_in_view(tmp_path: Path) -> None:
    truth = write_recording(tmp_path / "empty.db3", [FrameSpec()] * 8, SMALL, seed=6)
    rows = _described(_run(truth))
    assert len(rows) == 8
    for est, cam, _ in rows:
        assert est.status is TrackStatus.NO_PERSON and est.position_m is None
        assert est.confidence == 0.0 and not est.ok and cam is None


def test_depth_holes_never_give_a_point_at_zero_depth(tmp_path: Path) -> None:
    A = Person((0.1, 0.3, 0.25))
    frames = [FrameSpec(people=(A,))] * 4 + [FrameSpec(people=(A,), holes_at_shoulders=True)] * 6
    frames += [FrameSpec(people=(A,), no_depth_on_people=True)] * 6
    truth = write_recording(tmp_path / "holes.db3", frames, SMALL, seed=7)
    rows = _described(_run(truth, filter=None))
    assert len(rows) == 16
    n_ok_with_holes = 0
    for est, cam, ft in rows:
        i = [f.frame_number for f in truth.frames].index(est.frame_index)
        fs = frames[i]
        if fs.no_depth_on_people:
            # seen in colour, but no depth: an explicit "no person", never a guess
            assert est.status is TrackStatus.NO_PERSON and est.position_m is None
        elif est.ok:
            # holes at the shoulders: the depth comes from the chest between them, or nothing
            assert cam[2] > 1.0
            assert np.linalg.norm(est.position_m - ft.people[0].torso_centre_base_m) < TOL_M
            n_ok_with_holes += fs.holes_at_shoulders
        else:
            assert fs.holes_at_shoulders and est.position_m is None
    assert n_ok_with_holes >= 3  # the chest fallback really works on most hole frames


def test_dropped_frame_is_reported(short_clip: RecordingTruth) -> None:
    rows = _described(_run(short_clip))
    dropped_n = [f.frame_number for f in short_clip.frames if f.dropped][0]
    by_n = {est.frame_index: est for est, _, _ in rows}
    assert dropped_n not in by_n
    assert by_n[dropped_n + 1].dropped_frames == 1
    assert sum(est.dropped_frames for est, _, _ in rows) == 1
    assert all(est.ok for est, _, _ in rows)


def test_end_of_recording_gives_stale_not_a_fresh_estimate(short_clip: RecordingTruth) -> None:
    tracker = CameraHumanTracker(
        playback(short_clip.path), MediaPipePoseEstimator(), short_clip.extrinsics
    )
    with tracker:
        last_ok = None
        while not tracker.finished:
            est = tracker.read_latest()
            assert tracker.error is None, tracker.error
            if est.ok:
                last_ok = est
        assert last_ok is not None
        for _ in range(2):
            stale = tracker.read_latest()
            assert stale.status is TrackStatus.STALE and not stale.ok
            assert stale.t_s == last_ok.t_s and np.allclose(stale.position_m, last_ok.position_m)


def test_two_people_the_tracked_operator_is_kept(tmp_path: Path) -> None:
    """Policy (drivers.perception.tracker): the person being tracked stays tracked when a second
    one enters; when the first leaves, the other becomes the tracked person on a new track."""
    A = Person((0.1, 0.45, 0.25))
    B = Person((0.0, -0.5, 0.25), mirrored=True)
    frames = [FrameSpec(people=(A,))] * 8 + [FrameSpec(people=(A, B))] * 12
    frames += [FrameSpec(people=(B,))] * 10
    truth = write_recording(tmp_path / "two.db3", frames, SMALL, seed=8)
    cfg = TrackerConfig()
    tracker = CameraHumanTracker(
        playback(truth.path), MediaPipePoseEstimator(cfg.pose), truth.extrinsics, cfg
    )
    by_n = truth.by_frame_number()
    seen_b_track = None
    with tracker:
        while not tracker.finished:
            est = tracker.read_latest()
            assert tracker.error is None, tracker.error
            ft = by_n.get(est.frame_index)
            if ft is None or not est.ok:
                continue
            people = ft.people
            d = [np.linalg.norm(est.position_m - p.torso_centre_base_m) for p in people]
            if len(people) == 2:
                assert d[0] < TOL_M and d[1] > 0.5, est  # on A, not B, not in between
                track_a = tracker.track_id
            elif ft.people[0].torso_centre_base_m[1] < 0:  # only B left
                assert d[0] < TOL_M
                if seen_b_track is None:
                    seen_b_track = tracker.track_id
                    assert est.confidence <= cfg.new_track_confidence  # a new track starts low
    assert seen_b_track is not None and seen_b_track == track_a + 1


def test_corrupt_recording_is_an_error_not_a_short_run(tmp_path: Path, short_clip) -> None:
    import shutil
    import sqlite3

    p = tmp_path / "bad.db3"
    shutil.copy(short_clip.path, p)
    con = sqlite3.connect(p)
    (tid,) = con.execute("SELECT id FROM topics WHERE name LIKE '%Color_0/image/data%'").fetchone()
    (mid,) = con.execute(
        "SELECT id FROM messages WHERE topic_id = ? ORDER BY timestamp LIMIT 1 OFFSET 9", (tid,)
    ).fetchone()
    con.execute("UPDATE messages SET data = zeroblob(64) WHERE id = ?", (mid,))
    con.commit()
    con.close()
    tracker = CameraHumanTracker(playback(p), MediaPipePoseEstimator(), short_clip.extrinsics)
    with tracker:
        for _ in range(30):
            est = tracker.read_latest()
            if tracker.error is not None:
                break
        assert tracker.error is not None and "corrupt frame data" in str(tracker.error)
        assert str(p) in str(tracker.error)
        assert est.status is TrackStatus.STALE


def _warm(estimator: MediaPipePoseEstimator) -> MediaPipePoseEstimator:
    """The model's first image takes ~0.4 s (measured; seconds on a loaded machine), most of
    a short clip played in real time: pay it before the playback starts, so that what the
    real-time tests see does not depend on how long the machine takes to start a model."""
    estimator.estimate(np.zeros((SMALL.height, SMALL.width, 3), np.uint8))
    return estimator


def test_threaded_real_time_tracker(short_clip: RecordingTruth) -> None:
    cfg = TrackerConfig(camera=PlaybackCameraConfig(path=short_clip.path, real_time=True))
    from drivers.realsense.camera import make_camera_from_config

    tracker = CameraHumanTracker(
        make_camera_from_config(cfg.camera), _warm(MediaPipePoseEstimator()),
        short_clip.extrinsics, cfg,
    )
    assert tracker.threaded
    by_n = short_clip.by_frame_number()
    oks = []
    with tracker:
        import time

        deadline = time.monotonic() + 30.0
        while not tracker.finished and time.monotonic() < deadline:
            est = tracker.read_latest()  # never blocks
            if est.ok and est.frame_index in by_n:
                oks.append(est)
            time.sleep(0.01)
    assert tracker.finished and oks
    truth0 = short_clip.frames[0].people[0].torso_centre_base_m
    assert all(np.linalg.norm(e.position_m - truth0) < TOL_M for e in oks)


def test_built_from_config_files(tmp_path: Path, short_clip: RecordingTruth) -> None:
    ext_path = short_clip.extrinsics.save(tmp_path / "camera_to_robot.json")
    cfg = TrackerConfig(
        camera=PlaybackCameraConfig(path=short_clip.path), extrinsics_path=str(ext_path)
    )
    with make_tracker_from_config(cfg) as tracker:
        ests = [tracker.read_latest() for _ in range(12)]
    assert any(e.ok for e in ests)
    # a transform calibrated for another camera is refused, naming the file and the field
    other = CameraExtrinsics.load(ext_path)
    other.serial = "123456789012"
    other_path = other.save(tmp_path / "other.json")
    t = make_tracker_from_config(
        TrackerConfig(camera=cfg.camera, extrinsics_path=str(other_path))
    )
    with pytest.raises(DeviceError, match=r"other\.json: camera\.serial: calibrated for"):
        t.connect()
    assert not t.camera.is_connected
    hand = CameraExtrinsics.load(ext_path)
    hand.setup = "eye-in-hand"
    t = make_tracker_from_config(
        TrackerConfig(camera=cfg.camera, extrinsics_path=str(hand.save(tmp_path / "h.json")))
    )
    with pytest.raises(DeviceError, match=r"h\.json: setup: 'eye-in-hand' is not supported"):
        t.connect()
    with pytest.raises(DeviceError, match="tracker.extrinsics_path"):
        make_tracker_from_config(TrackerConfig(camera=cfg.camera))


def test_hips_guessed_on_an_occluder_are_not_used(tmp_path: Path) -> None:
    """A cart hides the lower body. MediaPipe then reports 'visible' hips on the cart or just
    above it (a smaller whole body fitted to the upper body); used, they put the centroid
    14-27 cm off (measured). The occlusion and torso-length checks drop them, and what is left
    is MediaPipe's shoulder error in this scene (a few cm, up to ~9 cm measured)."""
    from sim_backends.synthetic_camera import SceneOptions

    T = look_at([2.3, 0.0, 1.3], [0.0, 0.0, 0.6])
    frames = eased_walk((0.1, 0.5, 0.25), (0.3, -0.4, 0.25), 30, still_frames=5)
    truth = write_recording(tmp_path / "cart.db3", frames, SMALL, T, SceneOptions(cart=True),
                            seed=1)  # fmt: skip
    cfg = TrackerConfig(filter=None)
    tracker = CameraHumanTracker(
        playback(truth.path), MediaPipePoseEstimator(cfg.pose), truth.extrinsics, cfg
    )
    by_n = truth.by_frame_number()
    methods, errs, hip_visible = [], [], 0
    with tracker:
        while not tracker.finished:
            est = tracker.read_latest()
            assert tracker.error is None, tracker.error
            ft = by_n.get(est.frame_index)
            if ft is None or tracker.finished:
                continue
            assert est.ok
            m = tracker.last.measurement
            methods.append(m.method)
            hip_visible += int(tracker.last.pose.visibility[23] >= 0.5)
            errs.append(np.linalg.norm(est.position_m - ft.people[0].torso_centre_base_m))
    assert hip_visible >= 0.8 * len(methods)  # MediaPipe does claim to see the hips
    assert methods.count("shoulders+hips") <= 0.1 * len(methods)
    assert max(errs) < 0.12 and float(np.mean(errs)) < 0.06


def test_reconnect_starts_afresh(short_clip: RecordingTruth) -> None:
    tracker = CameraHumanTracker(
        playback(short_clip.path), MediaPipePoseEstimator(), short_clip.extrinsics
    )
    for _ in range(2):
        with tracker:
            ests = [tracker.read_latest() for _ in range(10)]
            assert any(e.ok for e in ests) and not tracker.finished
        assert not tracker.is_connected


class _SlowPose(MediaPipePoseEstimator):
    """The real model, made slower than the camera (as on an overloaded machine)."""

    def estimate(self, rgb):
        import time

        time.sleep(0.08)
        return super().estimate(rgb)


def test_frames_skipped_by_a_slow_tracker_are_reported(tmp_path: Path) -> None:
    """Real-time playback at 30 fps, processing at ~10 fps: the tracker keeps up by working on
    the newest frame, and every frame it never turned into an estimate shows up in
    ``dropped_frames`` of the estimates handed out."""
    import time

    frames = [FrameSpec(people=(Person((0.1, 0.3, 0.25)),))] * 30
    truth = write_recording(tmp_path / "paced.db3", frames, SMALL, seed=9, pace=True)
    cfg = TrackerConfig(camera=PlaybackCameraConfig(path=truth.path, real_time=True))
    from drivers.realsense.camera import make_camera_from_config

    tracker = CameraHumanTracker(
        make_camera_from_config(cfg.camera), _warm(_SlowPose()), truth.extrinsics, cfg
    )
    got = {}
    with tracker:
        deadline = time.monotonic() + 30.0
        while not tracker.finished and time.monotonic() < deadline:
            est = tracker.read_latest()
            if est.status is not TrackStatus.STALE and est.frame_index not in got:
                got[est.frame_index] = est
            time.sleep(0.005)
    assert tracker.finished and tracker.error is None
    numbers = sorted(got)
    assert len(numbers) >= 2  # (at ~10 fps over the 1 s clip: ~8 estimates)
    assert len(numbers) < 0.6 * (numbers[-1] - numbers[0] + 1)  # many frames were skipped
    # every frame between the first and the last estimate is either estimated or reported
    reported = sum(got[n].dropped_frames for n in numbers[1:])
    assert reported == (numbers[-1] - numbers[0] + 1) - len(numbers)
