"""The tracker recovers from a failed camera (a stall longer than the camera's timeout, a USB
hiccup): it reports the failure, reopens the camera with a backoff and gives fresh estimates
again. Unit tests with a scripted camera (one piece: the tracker's recovery), and one with a
real pyrealsense2 playback whose device is paused longer than the camera's timeout.

Budgets are counts and conditions; the deadlines only guard against a hang."""

from __future__ import annotations

import contextlib
import logging
import threading
import time

import numpy as np
import pytest

from drivers.base import HumanEstimate, TrackStatus
from drivers.perception.extrinsics import CameraExtrinsics, CameraIntrinsics
from drivers.perception.pose import MediaPipePoseEstimator, PoseEstimator
from drivers.perception.tracker import CameraHumanTracker, TrackerConfig
from drivers.realsense.camera import (
    Camera,
    CameraError,
    EndOfRecording,
    Frame,
    PlaybackCameraConfig,
    RecordingError,
)
from sim_backends.synthetic_camera import RecordingTruth

from .conftest import SMALL

HANG_GUARD_S = 60.0
INTR = CameraIntrinsics(32, 24, 30.0, 30.0, 16.0, 12.0)


class _NoPose(PoseEstimator):
    """Finds nobody: every processed frame is a fresh NO_PERSON estimate."""

    def __init__(self) -> None:
        self.resets = 0

    def estimate(self, rgb: np.ndarray):  # noqa: ANN201
        return None

    def reset(self) -> None:
        self.resets += 1


class _ScriptedCamera(Camera):
    """Delivers ``before`` frames, then fails (every read raises ``fail_with``, as the dead
    reader thread of a stalled pipeline does) until reopened; the first ``bad_reopens``
    reopens fail (the device is still away); then frames again, ``after`` of them, then
    EndOfRecording (``after=None``: frames for ever)."""

    name = "scripted"

    def __init__(self, before: int, bad_reopens: int, after: int | None,
                 fail_with: CameraError | None = None, pace_s: float = 0.0,
                 reopen_raises: type[Exception] = CameraError) -> None:
        self.reopen_raises = reopen_raises
        self.before, self.bad_reopens, self.after = before, bad_reopens, after
        self.fail_with = fail_with or CameraError("scripted: no frame for 0.1 s")
        self.pace_s = pace_s
        self.reopens = 0  # calls of reopen()
        self.reads_failed = 0
        self.frames_delivered = 0
        self._n = 0  # frame number
        self._left = before
        self._failed = False
        self._open = False
        self._second = False

    @property
    def is_connected(self) -> bool:
        return self._open

    def connect(self) -> None:
        self._open = True

    def disconnect(self) -> None:
        self._open = False

    def reopen(self) -> None:
        self.reopens += 1
        self._open = False
        if self.reopens <= self.bad_reopens:
            raise self.reopen_raises("scripted: no device connected")
        self._open, self._failed, self._second = True, False, True
        self._left = self.after

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return INTR

    def read(self, timeout_s: float = 2.0) -> Frame:
        assert self._open, "read from a closed camera"
        if self.pace_s:
            time.sleep(self.pace_s)
        if self._failed:
            self.reads_failed += 1
            raise self.fail_with
        if self._left is not None and self._left <= 0:
            if self._second:
                raise EndOfRecording("scripted: end of recording")
            self._failed = True
            self.reads_failed += 1
            raise self.fail_with
        if self._left is not None:
            self._left -= 1
        self._n += 1
        self.frames_delivered += 1
        return Frame(np.zeros((24, 32, 3), np.uint8), np.full((24, 32), 1000, np.uint16),
                     0.001, INTR, self._n / 30.0, self._n, time.monotonic())

    def read_latest(self) -> Frame | None:
        return self.read()


def _watch_recovery(tracker, check_error=None) -> tuple[bool, bool, HumanEstimate | None]:
    """Read a running tracker until its camera has failed and a fresh estimate of a frame
    after the failure (number > 5) has come (or the hang guard): whether it reported the
    error, whether its estimates were STALE meanwhile, and that fresh estimate."""
    saw_error = saw_stale = False
    deadline = time.monotonic() + HANG_GUARD_S
    while time.monotonic() < deadline:
        est = tracker.read_latest()
        if tracker.error is not None:
            if check_error is not None:
                assert check_error(tracker.error), tracker.error
            saw_error = True
            saw_stale = saw_stale or est.status is TrackStatus.STALE
        elif saw_error and est.status is TrackStatus.NO_PERSON and est.frame_index > 5:
            return saw_error, saw_stale, est
        time.sleep(0.002)
    return saw_error, saw_stale, None


def _tracker(cam: Camera, threaded: bool, **kw) -> tuple[CameraHumanTracker, _NoPose]:
    pose = _NoPose()
    ext = CameraExtrinsics(T_base_camera=np.eye(4), intrinsics=INTR)
    kw.setdefault("reopen_interval_s", 0.05)
    cfg = TrackerConfig(threaded=threaded, **kw)
    return CameraHumanTracker(cam, pose, ext, cfg), pose


@pytest.mark.parametrize("reopen_raises", [CameraError, RuntimeError])  # RuntimeError: rs's
def test_frame_by_frame_reports_the_failure_then_recovers(
        caplog: pytest.LogCaptureFixture, reopen_raises: type[Exception]) -> None:
    cam = _ScriptedCamera(before=3, bad_reopens=2, after=4, reopen_raises=reopen_raises)
    tracker, pose = _tracker(cam, threaded=False)
    caplog.set_level(logging.DEBUG, logger="drivers.perception.tracker")
    with tracker:
        fresh = [tracker.read_latest() for _ in range(3)]
        assert [e.status for e in fresh] == [TrackStatus.NO_PERSON] * 3
        assert [e.frame_index for e in fresh] == [1, 2, 3]
        stale = []
        deadline = time.monotonic() + HANG_GUARD_S
        while time.monotonic() < deadline:
            est = tracker.read_latest()
            if tracker.error is None:
                break
            assert tracker.recovering
            assert "no frame for" in str(tracker.error)
            stale.append(est)
        assert stale and all(e.status is TrackStatus.STALE for e in stale)
        # the estimate after the recovery is from a new frame
        assert est.status is TrackStatus.NO_PERSON and est.frame_index == 4
        assert cam.reopens == 3  # two failed attempts, the third worked
        assert tracker.camera_recoveries == 1
        assert pose.resets >= 1  # a new stream: MediaPipe's tracking starts afresh
        more = [tracker.read_latest() for _ in range(3)]
        assert [e.frame_index for e in more] == [5, 6, 7]
        # the end of the recording stays final: no reopen
        for _ in range(5):
            assert tracker.read_latest().status is TrackStatus.STALE
        assert tracker.finished and tracker.error is None and cam.reopens == 3
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1, [r.getMessage() for r in errors]  # reported once
    assert "no frame for" in errors[0].getMessage()
    assert tracker.perf()["camera_recoveries"] == 1


def test_threaded_tracker_recovers_and_gives_fresh_estimates() -> None:
    cam = _ScriptedCamera(before=5, bad_reopens=1, after=None, pace_s=0.005)
    tracker, _ = _tracker(cam, threaded=True)
    with tracker:
        saw_error, saw_stale, fresh_after = _watch_recovery(tracker)
        # the worker thread is still alive and processing
        n = tracker.frames_processed
        deadline = time.monotonic() + HANG_GUARD_S
        while tracker.frames_processed < n + 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert tracker.frames_processed >= n + 3
    assert saw_error and saw_stale
    assert fresh_after is not None
    assert cam.reopens == 2 and tracker.camera_recoveries == 1


class _InThread:
    """Stands for the worker process: ``_worker_main`` run in a thread of this process."""

    def __init__(self, target, args) -> None:  # noqa: ANN001
        def run() -> None:
            try:
                target(*args)
            finally:
                args[1].close()  # as the process's exit closes its end of the pipe

        self._t = threading.Thread(target=run, daemon=True)
        self._t.start()
        self.pid = None
        self.exitcode = None

    def join(self, timeout: float | None = None) -> None:
        self._t.join(timeout)

    def is_alive(self) -> bool:
        return self._t.is_alive()

    def kill(self) -> None:
        pass


def test_worker_process_protocol_reports_then_recovers(monkeypatch: pytest.MonkeyPatch) -> None:
    """The worker's loop (``_worker_main``, here in a thread with the scripted camera) and the
    parent (``ProcessHumanTracker``) over a real pipe: the parent sees the failure (STALE,
    ``error`` with the reason), then the recovery (``error`` cleared, ``camera_recoveries``)
    and fresh estimates; the worker keeps running through it."""
    import multiprocessing as mp

    import drivers.perception.tracker as tracker_mod
    from drivers.perception import worker

    cam = _ScriptedCamera(before=5, bad_reopens=1, after=None, pace_s=0.005)
    inner, _ = _tracker(cam, threaded=False)
    monkeypatch.setattr(tracker_mod, "make_camera_tracker", lambda cfg: inner)
    cfg = TrackerConfig(worker="process", schedule="max_rate", stale_after_s=0.5)
    parent_end, child_end = mp.Pipe(duplex=True)
    proc = _InThread(worker._worker_main, (cfg, child_end))
    assert parent_end.poll(HANG_GUARD_S)
    assert parent_end.recv()[0] == "ready"
    outer = worker.ProcessHumanTracker(cfg)
    outer._proc, outer._conn = proc, parent_end
    outer._rx = threading.Thread(target=outer._receive, daemon=True)
    outer._rx.start()
    try:
        saw_error, saw_stale, fresh_after = _watch_recovery(
            outer, check_error=lambda e: "no frame for" in e)
        assert proc.is_alive()
    finally:
        outer.disconnect()
    assert saw_error and saw_stale and fresh_after is not None
    assert outer.camera_recoveries == 1 and outer.perf()["camera_recoveries"] == 1
    assert cam.reopens == 2


def test_another_camera_coming_back_is_refused() -> None:
    """The camera that comes back is not the one the transform file was calibrated for: a
    final error naming both serials, not estimates in the wrong frame."""

    class _Swapped(_ScriptedCamera):
        @property
        def serial(self) -> str:
            return "222" if self.reopens else "111"

    cam = _Swapped(before=2, bad_reopens=0, after=None)
    pose = _NoPose()
    ext = CameraExtrinsics(T_base_camera=np.eye(4), intrinsics=INTR, serial="111")
    tracker = CameraHumanTracker(cam, pose, ext,
                                 TrackerConfig(threaded=False, reopen_interval_s=0.05))
    with tracker:
        for _ in range(2):
            assert tracker.read_latest().status is TrackStatus.NO_PERSON
        deadline = time.monotonic() + HANG_GUARD_S
        while cam.reopens == 0 and time.monotonic() < deadline:
            assert tracker.read_latest().status is TrackStatus.STALE
        for _ in range(5):
            assert tracker.read_latest().status is TrackStatus.STALE
        assert not tracker.recovering and "'111'" in str(tracker.error)
        assert "'222'" in str(tracker.error)
    assert cam.reopens == 1 and tracker.camera_recoveries == 0


@pytest.mark.parametrize("final", [
    RecordingError("x.db3: playback stopped after 3 of 9 recorded frames: corrupt frame data"),
    CameraError("scripted: no frame for 0.1 s"),
])
def test_final_failures_are_not_reopened(final: CameraError) -> None:
    """A corrupt recording stays an error; ``reopen_interval_s = 0`` turns recovery off."""
    cam = _ScriptedCamera(before=2, bad_reopens=0, after=None, fail_with=final)
    off = {} if isinstance(final, RecordingError) else {"reopen_interval_s": 0.0}
    tracker, _ = _tracker(cam, threaded=False, **off)
    with tracker:
        for _ in range(2):
            assert tracker.read_latest().status is TrackStatus.NO_PERSON
        for _ in range(10):
            assert tracker.read_latest().status is TrackStatus.STALE
        assert tracker.error is final and not tracker.recovering
    assert cam.reopens == 0 and tracker.camera_recoveries == 0


def test_real_playback_stalled_longer_than_the_timeout_recovers(
        short_clip: RecordingTruth) -> None:
    """Real-time pyrealsense2 playback, the playback device paused for longer than the
    camera's (small) timeout: the reader reports "no frame for", the tracker reopens the
    playback (which starts the file again) and the person is tracked again."""
    from drivers.realsense.camera import make_camera_from_config

    cfg = TrackerConfig(
        camera=PlaybackCameraConfig(path=short_clip.path, real_time=True, loop=True,
                                    timeout_s=0.3),
        reopen_interval_s=0.5,
    )
    cam = make_camera_from_config(cfg.camera)
    pose = MediaPipePoseEstimator()
    pose.estimate(np.zeros((SMALL.height, SMALL.width, 3), np.uint8))  # load the model first
    tracker = CameraHumanTracker(cam, pose, short_clip.extrinsics, cfg)
    truth0 = short_clip.frames[0].people[0].torso_centre_base_m

    def wait_for(cond, what: str) -> None:  # noqa: ANN001
        deadline = time.monotonic() + HANG_GUARD_S
        while not cond():
            assert time.monotonic() < deadline, f"hang guard: {what}"
            time.sleep(0.01)

    with tracker:
        wait_for(lambda: tracker.read_latest().ok, "a first estimate")
        errors_before = tracker.camera_recoveries

        def stalled() -> bool:
            """Pause the playback (the device is still there, the stream stalls) until the
            stall is reported; paused again on each poll, as the looping playback's restart
            of the file can undo a pause."""
            if tracker.error is not None or tracker.camera_recoveries > errors_before:
                return True
            with contextlib.suppress(RuntimeError):  # a playback being reopened
                cam._playback.pause()
            return False

        wait_for(stalled, "the stall reported")
        wait_for(lambda: tracker.camera_recoveries > errors_before, "the recovery")
        assert "no frame for 0.3 s" in str(tracker.last_camera_error)
        est = None

        def fresh() -> bool:
            nonlocal est
            est = tracker.read_latest()
            return est.ok and tracker.error is None

        wait_for(fresh, "a fresh estimate after the recovery")
    assert np.linalg.norm(est.position_m - truth0) < 0.05
