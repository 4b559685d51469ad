"""The human tracker in a worker process: :class:`ProcessHumanTracker`.

On the cell PC the controller's process also runs the 500 Hz RTDE reader, the 10 Hz tick,
the recorder and the web page; MediaPipe, the depth alignment and the frame copies in the same
process compete with them for the interpreter (the GIL) as well as for the cores. Here the
whole chain (camera or recording, MediaPipe, centroid, transform, filter:
:class:`drivers.perception.tracker.CameraHumanTracker`) runs in a child process (``spawn``),
which works on the newest frame and sends each estimate (a few numbers) through a pipe; the
parent keeps the newest one.

When it works (``TrackerConfig.schedule``): ``"consumer"`` (the default) processes one frame
per read of the consumer, timed so that the estimate is ready just before the next read (the
controller reads once per 10 Hz tick; the parent tells the worker when the next read is due,
and the worker starts on the newest frame that much earlier than its recent 90th-percentile
processing time, plus 5 ms). The 10 Hz sample then gets an estimate that is the processing
time plus at most one camera frame interval old, and perception costs a third of 30 fps.
``"max_rate"`` processes frames back to back, as fast as it can (the frames it skips are never
converted): more estimates, but each one waits on average half a processing time before a tick
takes it, and on 2 cores 30 fps of MediaPipe leaves little for the rest of the cell.

Phase-locked (``"consumer"`` with the controller's phase lock, runtime/controller/phase.py):
the controller plans each read (:meth:`ProcessHumanTracker.plan_read`: when it reads, and
that it wants the first frame arriving after a given time) and the worker processes that
frame the moment it arrives, instead of the newest frame at a lead before the read;
:meth:`~ProcessHumanTracker.frame_timing` gives the controller each estimate's frame number,
the frame's arrival and the estimate's arrival here, from which it places its tick;
:meth:`~ProcessHumanTracker.wait_estimate` lets it wait (bounded) for that frame's estimate.

``read_latest`` never blocks, and says
``STALE`` as the threaded tracker does (nothing for ``stale_after_s``, the end of a
recording, a failed camera). A failed camera is reopened in the worker as in the threaded
tracker: ``error`` holds the failure until the camera delivers again, ``camera_recoveries``
counts the recoveries. Errors at start-up (a missing recording, a wrong calibration
file, no camera) are raised by :meth:`connect` with the worker's message.

The worker's CPU time (every thread of that process: decoding, alignment, MediaPipe) comes
with each estimate, so :meth:`perf` gives the perception's CPU per processed frame as
measured, not estimated. The worker exits when the parent closes the pipe or dies.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import multiprocessing as mp
import os
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from drivers.base import (
    DeviceError,
    DeviceNotConnectedError,
    HumanEstimate,
    HumanTracker,
    TrackStatus,
)
from drivers.perception.tracker import latency_percentiles

log = logging.getLogger(__name__)

_START_TIMEOUT_S = 60.0  # importing MediaPipe and opening the camera in a fresh process
PACE_MARGIN_S = 0.005  # schedule "consumer": the estimate is meant to be ready this early


@contextlib.contextmanager
def _single_thread_blas():
    """Start the worker with numpy's OpenBLAS on one thread. Its extra thread busy-waits
    (``sched_yield`` in ``blas_thread_server``) after every matrix call of the tracker's small
    matrices: measured here, half a core of the perception process, more than MediaPipe."""
    keys = ("OPENBLAS_NUM_THREADS",)
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _pack(est: HumanEstimate) -> tuple:
    pos = None if est.position_m is None else tuple(float(v) for v in est.position_m)
    return (est.t_s, est.status.value, pos, est.confidence, est.frame_index, est.dropped_frames)


def _unpack(t: tuple) -> HumanEstimate:
    pos = None if t[2] is None else np.array(t[2], dtype=float)
    return HumanEstimate(t[0], TrackStatus(t[1]), pos, t[3], t[4], t[5])


def _worker_main(cfg: Any, conn: Any) -> None:  # pragma: no cover - runs in the child
    """The child: build the tracker, then process the newest frame, again and again."""
    from drivers.perception.tracker import make_camera_tracker

    stop = threading.Event()
    # when the consumer reads next, and the arrival time after which it wants its frame (None:
    # the newest at a lead before the read) (schedule "consumer")
    due: list[tuple[float, float | None] | None] = [None]
    new_due = threading.Event()

    def watch_parent() -> None:
        try:
            while not stop.is_set():
                if conn.poll(0.5):
                    msg = conn.recv()
                    if msg == "stop":
                        break
                    if isinstance(msg, tuple) and msg[0] == "due":
                        due[0] = (msg[1], msg[2] if len(msg) > 2 else None)
                        new_due.set()
                if os.getppid() == 1:
                    break
        except (EOFError, OSError):
            pass
        stop.set()
        new_due.set()

    nice_error = None
    if cfg.nice:  # before MediaPipe's threads start: they inherit it
        try:
            os.setpriority(os.PRIO_PROCESS, 0, int(cfg.nice))
        except OSError as e:
            nice_error = f"nice {cfg.nice} refused ({e.strerror}): at the parent's priority"
    try:
        tracker = make_camera_tracker(dataclasses.replace(cfg, worker="thread", threaded=False))
        tracker.connect()
    except BaseException as e:  # noqa: BLE001 - handed to the parent's connect()
        conn.send(("error", f"{e}"))
        return
    conn.send(("ready", tracker.camera.serial, nice_error))
    threading.Thread(target=watch_parent, daemon=True).start()
    cam = tracker.camera
    last_n = -1
    served: float | None = None
    took: deque[float] = deque(maxlen=20)  # recent wall time of one step (s)
    paced = cfg.schedule == "consumer"
    reported = False  # the parent was told of the camera failure in progress
    recoveries = 0
    try:
        while not stop.is_set():
            after = None
            if paced and due[0] is not None:
                d, after = due[0]
                if d == served:  # this read is served: wait for the next one
                    new_due.wait(0.5)
                    new_due.clear()
                    if due[0] is not None and due[0][0] == served:
                        served = None  # the consumer stopped reading: run free until it does
                    continue
                if after is None:  # the newest frame, early enough to be ready for the read
                    lead = (float(np.percentile(took, 90)) if took else 0.05) + PACE_MARGIN_S
                    wait = d - lead - time.monotonic()
                else:  # phase-locked: the frame wanted, as soon as it arrives
                    wait = after - time.monotonic()
                if wait > 0 and stop.wait(wait):
                    break
                served = d
                new_due.clear()  # wake up for the next read only
                if due[0] is not None and due[0][0] != d:
                    new_due.set()
            t0 = time.monotonic()
            est = tracker.step(max(0.2, cfg.stale_after_s), after_s=after)
            took.append(time.monotonic() - t0)
            if tracker.error is not None and not (reported and tracker.recovering):
                # told once per failure (a reopened camera failing again is the same one)
                reported = True
                conn.send(("error", f"{tracker.error}", tracker.recovering))
                if not tracker.recovering:
                    break
            if tracker.camera_recoveries != recoveries:  # the camera delivers again
                recoveries, reported = tracker.camera_recoveries, False
                conn.send(("recovered", recoveries))
            if tracker.finished:
                conn.send(("finished", ""))
                break
            if tracker.frames_processed == last_n:
                continue  # a timeout: no new frame (staleness is judged by the parent)
            last_n = tracker.frames_processed
            d = tracker.last
            conn.send(("est", _pack(est), d.pose_ms, d.total_ms, last_n,
                       int(getattr(cam, "frames_arrived", 0) or cam.frames_delivered),
                       time.process_time()))
    except (BrokenPipeError, EOFError, OSError):
        pass
    finally:
        stop.set()
        tracker.disconnect()


class ProcessHumanTracker(HumanTracker):
    """:class:`~drivers.perception.tracker.CameraHumanTracker` in a worker process (module
    docstring). ``cfg`` is a :class:`~drivers.perception.tracker.TrackerConfig`."""

    name = "camera_human_tracker"

    def __init__(self, cfg: Any) -> None:
        self.cfg = cfg
        self._proc: Any = None
        self._conn: Any = None
        self._rx: threading.Thread | None = None
        self._lock = threading.Lock()
        self._latest: HumanEstimate | None = None
        self._latest_host_t = 0.0
        self._last_ok: HumanEstimate | None = None
        self._last_given_fn: int | None = None
        self.nice_error: str | None = None  # [perception] nice refused by the OS
        self.finished = False
        self.error: str | None = None
        self.serial = ""
        self.frames_processed = 0
        self.camera_recoveries = 0  # the worker's camera reopened and delivering again
        self.frames_arrived = 0
        self.cpu_s = 0.0  # the worker process's CPU time so far
        self._first: tuple[int, float] | None = None  # (frames, cpu_s) at the first estimate
        self.pose_ms_history: deque[float] = deque(maxlen=5000)
        self.latency_ms_history: deque[float] = deque(maxlen=5000)
        self._reads: deque[float] = deque(maxlen=11)  # when the consumer read (schedule)
        # (frame number, the frame's arrival, the estimate's arrival here) of recent estimates
        self._timing: deque[tuple[int, float, float]] = deque(maxlen=30)
        self._new_est = threading.Condition(self._lock)
        self._planned_t = -1e9  # when the consumer last planned a read (plan_read)

    @property
    def is_connected(self) -> bool:
        return self._proc is not None

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def connect(self) -> None:
        if self._proc is not None:
            return
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_worker_main, args=(self.cfg, child), daemon=True,
                           name="hrc-perception")
        with _single_thread_blas():
            proc.start()
        child.close()
        if not parent.poll(_START_TIMEOUT_S):
            proc.kill()
            raise DeviceError(f"{self.name}: the perception worker did not start within "
                              f"{_START_TIMEOUT_S:.0f} s")
        try:
            kind, text, *more = parent.recv()
        except EOFError:
            proc.join(5)
            raise DeviceError(f"{self.name}: the perception worker exited at start-up (exit "
                              f"code {proc.exitcode})") from None
        if kind != "ready":
            proc.join(5)
            raise DeviceError(text)
        self.serial = text
        self.nice_error = more[0] if more else None  # [perception] nice refused
        if self.nice_error:
            log.warning("%s: %s", self.name, self.nice_error)
        self._proc, self._conn = proc, parent
        self.finished, self.error = False, None
        self._latest = self._last_ok = None
        self._last_given_fn = None
        self._rx = threading.Thread(target=self._receive, name="perception-rx", daemon=True)
        self._rx.start()

    def _receive(self) -> None:
        conn = self._conn
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                if self._proc is not None and not self.finished and self.error is None:
                    self.error = "the perception worker exited"
                return
            kind = msg[0]
            if kind == "est":
                _, packed, pose_ms, total_ms, n, arrived, cpu_s = msg
                est = _unpack(packed)
                with self._lock:
                    self._latest = est
                    self._latest_host_t = now = time.monotonic()
                    if est.frame_index >= 0:
                        self._timing.append((est.frame_index, est.t_s, now))
                    self._new_est.notify_all()
                    if est.ok:
                        self._last_ok = est
                    self.frames_processed, self.frames_arrived, self.cpu_s = n, arrived, cpu_s
                    if self._first is None:
                        self._first = (n, cpu_s)
                    self.pose_ms_history.append(pose_ms)
                    self.latency_ms_history.append(total_ms)
            elif kind == "finished":
                self.finished = True
                self._wake()
                return
            elif kind == "error":
                self.error = msg[1]
                log.error("%s: %s", self.name, msg[1])
                self._wake()
                if not (len(msg) > 2 and msg[2]):
                    return  # final; else the worker reopens the camera (tracker module)
            elif kind == "recovered":
                with self._lock:
                    self.camera_recoveries = msg[1]
                    self.error = None

    def _wake(self) -> None:
        with self._lock:
            self._new_est.notify_all()

    def disconnect(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = None
        if conn is not None:
            try:
                conn.send("stop")
            except (BrokenPipeError, OSError):
                pass
        if proc is not None:
            proc.join(5)
            if proc.is_alive():
                proc.kill()
                proc.join(2)
        if self._rx is not None:  # it ends on the pipe's EOF (the worker has exited): let
            self._rx.join(2)      # it, before closing the pipe under its recv()
            self._rx = None
        if conn is not None:
            conn.close()

    def _announce_next_read(self) -> None:
        """Schedule "consumer": tell the worker when the next read is due (this one plus the
        median interval between reads), so that it starts on the newest frame just in time."""
        now = time.monotonic()
        self._reads.append(now)
        if (self.cfg.schedule != "consumer" or len(self._reads) < 3
                or now - self._planned_t < 1.0):  # the consumer plans its reads itself
            return
        r = list(self._reads)
        period = float(np.median(np.diff(r)))
        if 0.02 <= period <= 1.0:
            try:
                self._conn.send(("due", now + period))
            except (BrokenPipeError, OSError):
                pass

    # ------------------------------------------------------------------ phase lock
    def frame_timing(self) -> list[tuple[int, float, float]]:
        """Recent estimates' (frame number, the frame's arrival on this PC, the estimate's
        arrival in this process), ``time.monotonic()`` seconds, oldest first; none unless
        the estimates carry the host's time (``time_base = "host"``, the real backend's)."""
        if self.cfg.time_base != "host":
            return []
        with self._lock:
            return list(self._timing)

    def plan_read(self, due_s: float, after_s: float) -> None:
        """The consumer's next read is at ``due_s`` and wants the estimate of the first frame
        that arrives after ``after_s``: the worker processes that frame as soon as it comes
        (schedule "consumer"; ignored by "max_rate")."""
        self._planned_t = time.monotonic()
        if self.cfg.schedule != "consumer" or self._conn is None:
            return
        try:
            self._conn.send(("due", float(due_s), float(after_s)))
        except (BrokenPipeError, OSError):
            pass

    def wait_estimate(self, after_s: float, until_s: float) -> bool:
        """Wait until the newest estimate is of a frame that arrived at or after ``after_s``,
        or ``time.monotonic()`` reaches ``until_s``, or the worker has ended; whether such an
        estimate is in."""
        with self._lock:
            while True:
                est = self._latest
                if est is not None and est.t_s >= after_s:
                    return True
                left = until_s - time.monotonic()
                if left <= 0 or self.finished or self.error is not None or self._proc is None:
                    return False
                self._new_est.wait(left)

    def read_latest(self) -> HumanEstimate:
        if self._proc is None:
            raise DeviceNotConnectedError(f"{self.name}: not connected")
        self._announce_next_read()
        with self._lock:
            est, host_t, ok = self._latest, self._latest_host_t, self._last_ok
        if est is None:
            return HumanEstimate(time.monotonic(), TrackStatus.STALE)
        if (self.error is not None or self.finished
                or time.monotonic() - host_t > self.cfg.stale_after_s):
            ref = ok or est
            return HumanEstimate(ref.t_s, TrackStatus.STALE, ref.position_m, 0.0,
                                 ref.frame_index, 0)
        dropped = est.dropped_frames
        if self._last_given_fn is not None:
            dropped = max(0, est.frame_index - self._last_given_fn - 1)
        self._last_given_fn = est.frame_index
        return dataclasses.replace(est, dropped_frames=dropped)

    def perf(self) -> dict:
        """Perception figures so far: frames processed and arrived, the pose network's time
        (median of the recent frames), the worker's CPU per processed frame."""
        with self._lock:
            pose = list(self.pose_ms_history)
            lat = latency_percentiles(self.latency_ms_history)
            first, n, cpu = self._first, self.frames_processed, self.cpu_s
        per_frame = None
        if first is not None and n > first[0]:
            per_frame = (cpu - first[1]) * 1000.0 / (n - first[0])
        return {"worker": "process", "pid": self.pid, "frames_processed": n,
                "frames_arrived": self.frames_arrived,
                "pose_ms_p50": float(np.median(pose)) if pose else None, **lat,
                "cpu_ms_per_frame": per_frame, "cpu_s": cpu,
                "camera_recoveries": self.camera_recoveries, "nice": self.cfg.nice,
                "nice_error": self.nice_error}
