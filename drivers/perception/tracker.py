"""The human tracker on a RealSense: camera -> MediaPipe pose -> torso centre -> robot base frame.

:class:`CameraHumanTracker` implements :class:`drivers.base.HumanTracker`. Per frame:

1. the camera hands out colour + depth aligned to colour (``drivers.realsense``);
2. MediaPipe Pose finds the person's landmarks in the colour image (``pose``);
3. the torso centre is measured in the camera frame from depth at the torso landmarks
   (``centroid``: what the centroid is, and what happens when the hips are hidden);
4. the camera-to-robot transform file (``extrinsics``) maps it into the robot base frame;
5. a constant-velocity Kalman filter smooths it (``filter``: its latency cost).

Every result is a :class:`drivers.base.HumanEstimate` with an explicit status: ``OK`` with a
position and a confidence; ``NO_PERSON`` (no person found, or a person without usable depth:
never a guessed point); ``STALE`` when no new frame has been processed for ``stale_after_s``
(camera unplugged, the end of a recording) - it carries the last position and its original
time, so ``age`` is visible, but ``ok`` is False. ``dropped_frames`` counts the camera frames
between this estimate and the previous one handed out that were never turned into an
estimate (lost on USB, skipped because processing was slower than the camera, or missing in a
recording).

**Two people in view: one operator is tracked.** MediaPipe Pose (solution API) returns one
person per frame and, in video mode, keeps following the person it found (it only re-runs its
detector when that person is lost). So while the operator stays in view, a second person
walking in is ignored; when the operator leaves or is hidden, the next person detected becomes
the tracked one. A position jump larger than a person can walk in the elapsed time restarts
the filter at the new person (the estimate never slides across the space between two
people), and the first ``new_track_frames`` estimates of a new track have their confidence
multiplied by ``new_track_confidence``; ``track_id`` counts these restarts. Picking "the
closest person to the robot" instead would need a multi-person detector and would make a
visitor walking past the robot the operator, so it is not done.

Two ways to run: frame by frame (``threaded=False``: ``read_latest`` reads and processes the
next frame; for recordings and tests, every frame in order) or with a worker thread
(``threaded=True``, the default for a live camera: the worker always processes the newest
frame, ``read_latest`` never blocks).

**A camera that fails comes back.** When the camera reports a failure (its reader got no frame
for its ``timeout_s``, e.g. after a machine stall or a USB hiccup, or pyrealsense2 raised an
error), ``error`` is set and logged once, and the estimates are ``STALE`` (with the last
position); the tracker then reopens the camera (``Camera.reopen``) after 0.25 s, 0.5 s, 1 s,
then every ``reopen_interval_s`` (2 s) for as long as it takes, and clears ``error`` with the
first frame processed after a reopen (``camera_recoveries`` counts these). A reopen is a new
stream: the filter and MediaPipe's tracking start afresh. The end of a recording
(``EndOfRecording``), a corrupt recording (``RecordingError``) and a failure in processing a
frame stay final; ``reopen_interval_s = 0`` makes every camera failure final.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from drivers.base import DeviceError, HumanEstimate, HumanTracker, TrackStatus
from drivers.perception.centroid import TorsoConfig, TorsoMeasurement, measure_torso
from drivers.perception.extrinsics import CameraExtrinsics
from drivers.perception.filter import ConstantVelocityKalman, KalmanConfig
from drivers.perception.pose import MediaPipePoseConfig, Pose2D, PoseEstimator
from drivers.realsense.camera import (
    Camera,
    CameraConfig,
    CameraError,
    EndOfRecording,
    Frame,
    FrameTimeout,
    PlaybackCameraConfig,
    RealSenseCameraConfig,
    RecordingError,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackerConfig:
    camera: CameraConfig = field(default_factory=PlaybackCameraConfig)
    extrinsics_path: str = ""
    pose: MediaPipePoseConfig = field(default_factory=MediaPipePoseConfig)
    torso: TorsoConfig = field(default_factory=TorsoConfig)
    filter: KalmanConfig | None = field(default_factory=KalmanConfig)  # None: raw centroids
    stale_after_s: float = 0.5
    # "sensor": HumanEstimate.t_s = the frame's sensor timestamp; "host": time.monotonic() when
    # the frame arrived (the clock of drivers.base.WallClock); "auto": host for a live camera,
    # sensor for playback
    time_base: str = "auto"
    threaded: bool | None = None  # None: True for a live camera, False for playback
    new_track_confidence: float = 0.5
    new_track_frames: int = 3
    check_serial: bool = True  # refuse a transform file calibrated for another camera
    # "up" in camera coordinates for the torso extrapolation (shoulders minus half a torso).
    # None: the robot base's +z seen from the camera, through the transform file (gravity's up
    # whatever the camera's tilt). Without a calibration (the identity transform) that would be
    # the optical axis: give the image's up, (0, -1, 0), instead.
    up_camera: tuple[float, float, float] | None = None
    # "thread": in this process (``threaded`` decides how); "process": in a worker process
    # (drivers.perception.worker), away from the controller's threads and interpreter lock
    worker: str = "thread"
    # worker "process": "consumer" processes one frame per read of the consumer, ready just
    # before it; "max_rate" frames back to back (drivers.perception.worker)
    schedule: str = "consumer"
    # worker "process": its nice value (0: the parent's; -20..19, lower runs first), set before
    # MediaPipe starts its threads so that they have it too; below 0 needs CAP_SYS_NICE,
    # refused it says so (``nice_error``) and runs at the parent's. A scheduling priority,
    # not a safety function
    nice: int = 0
    # a failed camera is reopened after 0.25 s, doubling up to every this many seconds, until
    # it delivers again (module docstring); 0: a camera failure is final
    reopen_interval_s: float = 2.0


def latency_percentiles(history) -> dict:
    """``estimate_ms_p50`` / ``_p99``: from a frame's arrival in the tracker's process to its
    estimate (the pose network, the centroid, the filter; recent frames), None before one."""
    a = np.asarray(list(history), dtype=float)
    if not len(a):
        return {"estimate_ms_p50": None, "estimate_ms_p99": None}
    return {"estimate_ms_p50": float(np.percentile(a, 50)),
            "estimate_ms_p99": float(np.percentile(a, 99))}


@dataclass
class FrameDiagnostics:
    """What happened to the last processed frame (for logs, tests and the benchmark)."""

    frame: Frame | None = None
    pose: Pose2D | None = None
    measurement: TorsoMeasurement | None = None
    position_camera_m: np.ndarray | None = None  # filtered, camera frame
    pose_ms: float = 0.0
    # from the frame's arrival in this process (before depth alignment) to the estimate; with
    # frame-by-frame prefetching this includes the time the frame waited in the queue
    total_ms: float = 0.0
    restarted: bool = False


class CameraHumanTracker(HumanTracker):
    """HumanTracker on a camera, a pose estimator and a camera-to-robot transform."""

    name = "camera_human_tracker"

    def __init__(
        self,
        camera: Camera,
        estimator: PoseEstimator,
        extrinsics: CameraExtrinsics,
        cfg: TrackerConfig | None = None,
    ) -> None:
        self.camera = camera
        self.estimator = estimator
        self.extrinsics = extrinsics
        self.cfg = cfg or TrackerConfig()
        if self.cfg.time_base not in ("auto", "sensor", "host"):
            raise ValueError(f"tracker.time_base: expected auto, sensor or host, got "
                             f"{self.cfg.time_base!r}")  # fmt: skip
        live = isinstance(getattr(camera, "cfg", None), RealSenseCameraConfig)
        real_time = bool(getattr(getattr(camera, "cfg", None), "real_time", False))
        self.time_base = (
            ("host" if live else "sensor") if self.cfg.time_base == "auto" else self.cfg.time_base
        )
        self.threaded = (live or real_time) if self.cfg.threaded is None else self.cfg.threaded
        self._R = extrinsics.T_base_camera[:3, :3]
        if self.cfg.up_camera is not None:
            up = np.asarray(self.cfg.up_camera, dtype=float)
            if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) < 1e-9:
                raise ValueError(f"tracker.up_camera: expected a non-zero 3-vector, got "
                                 f"{self.cfg.up_camera!r}")  # fmt: skip
            self._up_cam = up / np.linalg.norm(up)
        else:
            self._up_cam = self._R.T @ np.array([0.0, 0.0, 1.0])
        self._filter = ConstantVelocityKalman(self.cfg.filter) if self.cfg.filter else None
        self.track_id = 0
        self._frames_in_track = 0
        self.last = FrameDiagnostics()
        self._last_ok: HumanEstimate | None = None
        self._last_given_fn: int | None = None
        self._latest: HumanEstimate | None = None
        self._latest_host_t = 0.0
        self.finished = False  # end of a recording reached
        self.error: BaseException | None = None
        self._connected = False
        self._ever_connected = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self.frames_processed = 0
        self.camera_recoveries = 0  # reopens after a camera failure that gave frames again
        self.recovering = False  # error is a camera failure that a reopen may cure
        self.last_camera_error: CameraError | None = None  # kept after a recovery
        self._reopen_wait_s = 0.0
        self._next_reopen_t = 0.0
        self._reopened = False
        # recent per-frame timings (bounded), for monitoring and the benchmark
        self.pose_ms_history: deque[float] = deque(maxlen=5000)
        self.latency_ms_history: deque[float] = deque(maxlen=5000)

    # ------------------------------------------------------------------ Device

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        if self._connected:
            return
        ext = self.extrinsics
        src = ext.source or "<camera-to-robot transform>"
        if ext.setup != "eye-to-hand":
            raise DeviceError(
                f"{src}: setup: {ext.setup!r} is not supported by the human tracker (the camera "
                "must be fixed in the cell: 'eye-to-hand')"
            )
        self.camera.connect()
        try:
            self._check_serial()
        except BaseException:
            self.camera.disconnect()
            raise
        if self._ever_connected:
            self._fresh_stream()
            self._latest = self._last_ok = None
        self._ever_connected = True
        self._connected = True
        self.finished = False
        self.error = None
        self.recovering = self._reopened = False
        if self.threaded:
            self._stop.clear()
            self._worker = threading.Thread(target=self._run, name="human-tracker", daemon=True)
            self._worker.start()

    def _check_serial(self) -> None:
        """Refuse a camera other than the one the transform file was calibrated for."""
        ext = self.extrinsics
        serial = self.camera.serial
        if self.cfg.check_serial and ext.serial and serial and ext.serial != serial:
            raise DeviceError(
                f"{ext.source or '<camera-to-robot transform>'}: camera.serial: calibrated for "
                f"camera {ext.serial!r}, but the camera is {serial!r}; recalibrate or set "
                "tracker.check_serial = false"
            )

    def _fresh_stream(self) -> None:
        """A new stream: MediaPipe's tracking state and the filter belong to the old one."""
        self.estimator.reset()
        if self._filter is not None:
            self._filter.reset()
        self._last_given_fn = None

    # ------------------------------------------------------------------ camera recovery

    def _camera_failed(self, e: CameraError) -> None:
        """Report a camera failure (once) and, unless it is final, plan the first reopen."""
        first = self.error is None  # not a reopened camera that failed again
        self.error = self.last_camera_error = e
        self.recovering = self.cfg.reopen_interval_s > 0 and not isinstance(e, RecordingError)
        self._reopened = False
        if first:
            self._reopen_wait_s = min(0.25, self.cfg.reopen_interval_s)
        self._next_reopen_t = time.monotonic() + self._reopen_wait_s
        then = (f"; reopening it (every {self.cfg.reopen_interval_s:g} s at most)"
                if self.recovering else "")
        (log.error if first else log.debug)("%s: %s%s", self.name, e, then)

    def _try_reopen(self) -> bool:
        """Reopen the camera if the next attempt is due; whether it is open again."""
        if time.monotonic() < self._next_reopen_t:
            return False
        try:
            self.camera.reopen()
        except (CameraError, RuntimeError) as e:  # still away (pyrealsense2 raises RuntimeError)
            self._reopen_wait_s = min(2 * self._reopen_wait_s, self.cfg.reopen_interval_s)
            self._next_reopen_t = time.monotonic() + self._reopen_wait_s
            log.debug("%s: reopening the camera failed: %s", self.name, e)
            return False
        try:
            self._check_serial()
        except DeviceError as e:  # another camera came back: final
            self.camera.disconnect()
            self.error, self.recovering = e, False
            log.error("%s: %s", self.name, e)
            return False
        log.info("%s: camera reopened", self.name)
        self._fresh_stream()
        self._reopened = True
        return True

    def _frame_after_failure(self) -> None:
        """A frame was processed: a failure before it is over."""
        if self.error is not None and self._reopened:
            self.error = None
            self.recovering = self._reopened = False
            self.camera_recoveries += 1
            log.warning("%s: camera delivers again (recovery %d)", self.name,
                        self.camera_recoveries)

    def disconnect(self) -> None:
        self._stop.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
            self._worker = None
        if self._connected:
            self.camera.disconnect()
        self.estimator.close()
        self._connected = False

    def perf(self) -> dict:
        """Perception figures so far (see drivers.perception.worker.ProcessHumanTracker.perf;
        in this process the perception's CPU cannot be told from the rest: None)."""
        pose = list(self.pose_ms_history)
        return {"worker": "thread", "pid": None, "frames_processed": self.frames_processed,
                "frames_arrived": int(getattr(self.camera, "frames_arrived", 0)
                                      or getattr(self.camera, "frames_delivered", 0)),
                "pose_ms_p50": float(np.median(pose)) if pose else None,
                **latency_percentiles(self.latency_ms_history),
                "cpu_ms_per_frame": None, "cpu_s": None,
                "camera_recoveries": self.camera_recoveries}

    # ------------------------------------------------------------------ reading

    def read_latest(self) -> HumanEstimate:
        """Threaded: the newest estimate, never blocks. Frame by frame: processes the next frame
        (``STALE`` once the recording has ended)."""
        if not self._connected:
            from drivers.base import DeviceNotConnectedError

            raise DeviceNotConnectedError(f"{self.name}: not connected")
        if not self.threaded:
            return self.step()
        with self._lock:
            est = self._latest
            host_t = self._latest_host_t
        if est is None:  # nothing processed yet: no information, not "nobody there"
            return HumanEstimate(self._now(), TrackStatus.STALE)
        if (
            self.error is not None
            or self.finished
            or time.monotonic() - host_t > self.cfg.stale_after_s
        ):
            return self._stale(est)
        return self._give(est)

    def step(self, timeout_s: float | None = None, after_s: float | None = None
             ) -> HumanEstimate:
        """Read the next frame and process it (frame-by-frame use). ``after_s``: the first
        frame that reaches the PC at or after this ``time.monotonic()`` (a real-time camera's
        ``read_after``; the phase-locked tick, drivers.perception.worker)."""
        if self.finished:
            return self._stale(self._latest)
        if self.error is not None and not self._reopened:
            if not self.recovering:
                return self._stale(self._latest)
            if not self._try_reopen():
                # wait (bounded) for the next attempt rather than spin
                left = self._next_reopen_t - time.monotonic()
                if left > 0:
                    self._stop.wait(min(left, timeout_s or 0.2))
                return self._stale(self._latest)
        try:
            if after_s is not None and hasattr(self.camera, "read_after"):
                frame = self.camera.read_after(after_s, timeout_s or 2.0)
            else:
                frame = self.camera.read(timeout_s) if timeout_s else self.camera.read()
        except EndOfRecording:
            self.finished = True
            return self._stale(self._latest)
        except FrameTimeout:
            return self._stale(self._latest)  # the camera may come back
        except CameraError as e:
            self._camera_failed(e)
            return self._stale(self._latest)
        est = self.process(frame)
        self._latest = est
        self._latest_host_t = time.monotonic()
        self._frame_after_failure()
        return self._give(est)

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.error is not None and not self._reopened:
                if not self.recovering:
                    return
                if not self._try_reopen():
                    self._stop.wait(max(0.0, min(self._next_reopen_t - time.monotonic(), 0.5)))
                    continue
            try:
                frame = self.camera.read(max(0.2, self.cfg.stale_after_s))
            except EndOfRecording:
                self.finished = True
                return
            except FrameTimeout:
                continue  # staleness is reported by read_latest
            except CameraError as e:
                self._camera_failed(e)
                continue
            try:
                est = self.process(frame)
            except Exception as e:  # noqa: BLE001 - reported through error + STALE
                self.error = e
                log.exception("%s: processing frame %d failed", self.name, frame.frame_number)
                return
            with self._lock:
                self._latest = est
                self._latest_host_t = time.monotonic()
            self._frame_after_failure()

    def _give(self, est: HumanEstimate) -> HumanEstimate:
        """Stamp the frames lost since the previous estimate handed out."""
        dropped = 0
        if self._last_given_fn is not None and est.frame_index > self._last_given_fn + 1:
            dropped = est.frame_index - self._last_given_fn - 1
        if self._last_given_fn is None:
            dropped = est.dropped_frames
        self._last_given_fn = est.frame_index
        return dataclasses.replace(est, dropped_frames=dropped)

    def _stale(self, est: HumanEstimate | None) -> HumanEstimate:
        ref = self._last_ok or est
        if ref is None:
            return HumanEstimate(self._now(), TrackStatus.STALE)
        return HumanEstimate(
            ref.t_s, TrackStatus.STALE, ref.position_m, 0.0, ref.frame_index, 0
        )

    def _now(self) -> float:
        return time.monotonic() if self.time_base == "host" else (
            self.last.frame.t_s if self.last.frame is not None else 0.0
        )

    # ------------------------------------------------------------------ processing

    def process(self, frame: Frame) -> HumanEstimate:
        """Turn one frame into an estimate (also updates the filter and ``last``)."""
        t0 = time.perf_counter()
        t_est = frame.host_t_s if self.time_base == "host" else frame.t_s
        diag = FrameDiagnostics(frame=frame)
        if not frame.has_depth:
            raise CameraError(f"{self.camera.name}: frame {frame.frame_number} has no depth")
        pose = self.estimator.estimate(frame.color)
        t1 = time.perf_counter()
        diag.pose = pose
        diag.pose_ms = (t1 - t0) * 1000.0
        self.frames_processed += 1
        if pose is None:
            meas = TorsoMeasurement(None, 0.0, "none", "no person detected")
        else:
            meas = measure_torso(
                pose, frame.depth_view(), frame.intrinsics, self._up_cam, self.cfg.torso
            )
        diag.measurement = meas
        if not meas.ok:
            est = HumanEstimate(
                t_est, TrackStatus.NO_PERSON, None, 0.0, frame.frame_number, frame.dropped_frames
            )
        else:
            assert meas.centroid_camera_m is not None
            p_base = self.extrinsics.camera_to_base(meas.centroid_camera_m)
            conf = meas.confidence
            if self._filter is not None:
                p_base, restarted = self._filter.update(frame.t_s, p_base, max(conf, 0.05))
                diag.restarted = restarted
                if restarted:
                    self.track_id += 1
                    self._frames_in_track = 0
            elif self._last_ok is None:
                self.track_id += 1
            self._frames_in_track += 1
            if self.track_id > 1 and self._frames_in_track <= self.cfg.new_track_frames:
                conf *= self.cfg.new_track_confidence
            diag.position_camera_m = self.extrinsics.base_to_camera(p_base)
            est = HumanEstimate(
                t_est, TrackStatus.OK, np.asarray(p_base, float), float(conf),
                frame.frame_number, frame.dropped_frames,
            )  # fmt: skip
            self._last_ok = est
        diag.total_ms = (time.monotonic() - frame.host_t_s) * 1000.0
        self.pose_ms_history.append(diag.pose_ms)
        self.latency_ms_history.append(diag.total_ms)
        self.last = diag
        return est


def check_tracker_config(cfg: TrackerConfig) -> None:
    """The choices of ``cfg`` that name a mode (``worker``, ``schedule``) are known ones."""
    if cfg.worker not in ("thread", "process"):
        raise DeviceError(f"tracker.worker: expected 'thread' or 'process', got {cfg.worker!r}")
    if cfg.schedule not in ("consumer", "max_rate"):
        raise DeviceError(f"tracker.schedule: expected 'consumer' or 'max_rate', got "
                          f"{cfg.schedule!r}")


def make_camera_tracker(cfg: TrackerConfig) -> CameraHumanTracker:
    """Camera, MediaPipe pose and the transform file from ``cfg``, in this process (heavy
    imports happen here), whatever ``cfg.worker`` says; the worker process builds its tracker
    with it. :func:`drivers.perception.factory.make_tracker_from_config` is what a user calls
    (it honours ``worker``)."""
    check_tracker_config(cfg)
    from drivers.perception.pose import MediaPipePoseEstimator
    from drivers.realsense.camera import make_camera_from_config

    if not cfg.extrinsics_path:
        raise DeviceError("tracker.extrinsics_path: no camera-to-robot transform file given")
    ext = CameraExtrinsics.load(cfg.extrinsics_path)
    camera = make_camera_from_config(cfg.camera)
    return CameraHumanTracker(camera, MediaPipePoseEstimator(cfg.pose), ext, cfg)
