"""The two pyrealsense2 cameras: a live D435i and playback of a recording.

Both go through ``rs.pipeline`` and share the frame conversion (depth aligned to colour with
``rs.align``, colour converted to RGB, frame-number gaps counted as dropped frames). A live
camera and real-time playback run a reader thread that keeps the newest frame (so
``read_latest`` never blocks and a slow consumer loses frames, which it is told about);
frame-by-frame playback hands out every recorded frame, in order; by default a prefetch
thread decodes and aligns the next frames (a bounded queue, so nothing is dropped) while the
consumer works on the current one, which uses the second core.

Facts this relies on (measured with pyrealsense2 2.59): playback with ``set_real_time(False)``
waits for the consumer, so no frame is dropped after the start; the first few framesets of a
file are sometimes not delivered, and there a colour frame can come paired with the next depth
frame (such pairs, more than 0.75 frame periods apart, are skipped); at the end of the file
the playback status turns ``stopped``; a frame whose data cannot be decoded makes playback stop
*silently* there, so the end of a ``.db3`` file is checked against the last frame number in
its metadata and an early stop is a :class:`RecordingError`.

Importing this module imports ``pyrealsense2``; use :func:`drivers.realsense.camera.
make_camera_from_config` to keep that lazy.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyrealsense2 as rs

from drivers.perception.extrinsics import CameraIntrinsics
from drivers.realsense.base import (
    Camera,
    CameraError,
    EndOfRecording,
    Frame,
    FrameTimeout,
    PlaybackCameraConfig,
    RealSenseCameraConfig,
    RecordingError,
)
from drivers.realsense.recording import RecordingInfo, inspect_recording

_POLL_S = 0.05  # how often frame-by-frame playback checks whether the file has ended
_EOF = object()  # end-of-file marker in the prefetch queue
_MAX_PAIR_SKEW_PERIODS = 0.75


def _to_rgb(color_frame: Any) -> np.ndarray:
    fmt = color_frame.profile.format()
    img = np.asanyarray(color_frame.get_data())
    if fmt == rs.format.rgb8:
        return img.copy()
    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(img[:, :, ::-1])
    if fmt == rs.format.rgba8:
        return np.ascontiguousarray(img[:, :, :3])
    if fmt == rs.format.bgra8:
        return np.ascontiguousarray(img[:, :, 2::-1])
    if fmt == rs.format.yuyv:
        import cv2

        return cv2.cvtColor(img.reshape(img.shape[0], -1, 2), cv2.COLOR_YUV2RGB_YUYV)
    raise CameraError(f"unsupported colour format {fmt} (expected rgb8, bgr8, rgba8, bgra8, yuyv)")


class _PipelineCamera(Camera):
    """What the live and the playback camera share."""

    def __init__(self, align: bool, require_depth: bool, timeout_s: float,
                 depth_alignment: str = "frame", convert_on_read: bool = False,
                 loop: bool = False) -> None:
        self._want_align = align
        self._want_patches = align and depth_alignment == "patches"
        self._convert_on_read = convert_on_read
        self._loop = loop
        self._patch_geom: tuple | None = None  # (depth intr, colour intr, R, t) for patches
        # looping playback: what the restarts add to the file's frame numbers and timestamps
        self._fn_base = 0
        self._t_base_ms = 0.0
        self._raw_last: tuple[int, float] | None = None
        self._period_ms = 1000.0 / 30
        self.frames_arrived = 0  # framesets the reader thread received (converted or not)
        self._require_depth = require_depth
        self._timeout_s = float(timeout_s)
        self._pipe: Any = None
        self._profile: Any = None
        self._align: Any = None
        self._intr: CameraIntrinsics | None = None
        self._serial = ""
        self._depth_scale = 0.001
        self._last_fn: int | None = None  # frame number of the last frame handed out
        self._skipped_incomplete = 0
        self._max_skew_ms = 1000.0
        self._last_seen_fn: int | None = None  # highest colour frame number seen (incl. skipped)
        # reader thread (live / real-time playback)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._latest_seq = 0
        self._given_seq = 0
        self._thread_error: BaseException | None = None
        self._eof = False
        self.frames_delivered = 0  # distinct frames handed out since connect

    # ------------------------------------------------------------------ Device

    @property
    def is_connected(self) -> bool:
        return self._pipe is not None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        if self._intr is None:
            raise CameraError(f"{self._describe()}: not connected")
        return self._intr

    @property
    def serial(self) -> str:
        return self._serial

    def disconnect(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=max(2.0, self._timeout_s + 1.0))
            self._thread = None
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError:
                pass  # already stopped (end of a recording)
            self._pipe = None
            self._profile = None

    def _describe(self) -> str:
        return self.name

    # ------------------------------------------------------------------ set-up helpers

    def _reset_state(self) -> None:
        self._last_fn = None
        self._last_seen_fn = None
        self._skipped_incomplete = 0
        self.frames_delivered = 0
        self._latest = None
        self._latest_seq = self._given_seq = 0
        self._thread_error = None
        self._eof = False

    def _after_start(self, profile: Any) -> None:
        self._reset_state()
        self._profile = profile
        streams = {s.stream_type(): s for s in profile.get_streams()}
        if rs.stream.color not in streams:
            raise CameraError(f"{self._describe()}: no colour stream")
        if self._require_depth and rs.stream.depth not in streams:
            raise CameraError(f"{self._describe()}: no depth stream")
        cprof = streams[rs.stream.color].as_video_stream_profile()
        self._intr = CameraIntrinsics.from_rs(cprof.get_intrinsics())
        fps = max(1, int(cprof.fps()))
        # colour and depth of one frameset: a recording's playback can pair a colour frame with
        # the next depth frame (one period apart); a live camera's unsynchronised sensors can be
        # up to half a period apart
        self._max_skew_ms = _MAX_PAIR_SKEW_PERIODS * 1000.0 / fps
        dev = profile.get_device()
        try:
            self._serial = dev.get_info(rs.camera_info.serial_number)
        except RuntimeError:
            self._serial = ""
        if rs.stream.depth in streams:
            try:
                self._depth_scale = float(dev.first_depth_sensor().get_depth_scale())
            except RuntimeError:
                self._depth_scale = 0.001
            if self._want_align:
                self._patch_geom = self._patch_geometry(streams) if self._want_patches else None
                if self._patch_geom is None:
                    self._align = rs.align(rs.stream.color)
        self._period_ms = 1000.0 / fps
        self._fn_base, self._t_base_ms, self._raw_last = 0, 0.0, None
        self.frames_arrived = 0

    def _patch_geometry(self, streams: dict) -> tuple | None:
        """Depth and colour intrinsics and the depth-to-colour transform, when the patches can
        be aligned exactly (pinhole streams); else None (rs.align on the whole frame)."""
        from drivers.perception.align import patch_alignment_possible

        dprof = streams[rs.stream.depth].as_video_stream_profile()
        cprof = streams[rs.stream.color].as_video_stream_profile()
        di = CameraIntrinsics.from_rs(dprof.get_intrinsics())
        ci = CameraIntrinsics.from_rs(cprof.get_intrinsics())
        if not patch_alignment_possible(di, ci):
            return None
        ext = dprof.get_extrinsics_to(cprof)
        R = np.array(ext.rotation, dtype=float).reshape(3, 3).T  # librealsense: column-major
        return di, ci, R, np.array(ext.translation, dtype=float)

    def _number(self, c: Any) -> tuple[int, float]:
        """(frame number, timestamp ms) of a colour frame; a looping playback's restarts
        continue the count."""
        fn, t = int(c.get_frame_number()), float(c.get_timestamp())
        if self._loop:
            last = self._raw_last
            if last is not None and fn < last[0]:  # the file started again
                self._fn_base += last[0] + 1
                self._t_base_ms += last[1] + self._period_ms
            self._raw_last = (fn, t)
            return fn + self._fn_base, t + self._t_base_ms
        return fn, t

    def _convert(self, fs: Any, host_t: float | None = None,
                 number: tuple[int, float] | None = None) -> Frame | None:
        """A frameset -> Frame; None if it lacks a stream we need (counted as dropped).
        ``host_t``: when it arrived (default now); ``number``: its (frame number, timestamp
        ms) if already taken (see :meth:`_number`)."""
        host_t = time.monotonic() if host_t is None else host_t
        if self._align is not None:
            fs = self._align.process(fs)
        c = fs.get_color_frame()
        d = fs.get_depth_frame()
        if c and number is None:
            number = self._number(c)
        if c:
            self._last_seen_fn = max(self._last_seen_fn or 0, number[0])
        if not c or (self._require_depth and not d):
            self._skipped_incomplete += 1
            return None
        if d and abs(c.get_timestamp() - d.get_timestamp()) > self._max_skew_ms:
            # the syncer paired frames of different instants (seen at the start of playbacks)
            self._skipped_incomplete += 1
            return None
        depth = None
        aligned = None
        scale = self._depth_scale
        if d:
            try:
                scale = float(d.get_units())
            except (AttributeError, RuntimeError):
                pass
            raw = np.asanyarray(d.get_data()).copy()
            if self._patch_geom is not None:
                from drivers.perception.align import PatchAlignedDepth

                di, ci, R, t = self._patch_geom
                aligned = PatchAlignedDepth(raw, scale, di, ci, R, t)
            else:
                depth = raw
        assert self._intr is not None
        intr = self._intr
        if c.get_width() != intr.width or c.get_height() != intr.height:
            intr = CameraIntrinsics.from_rs(c.profile.as_video_stream_profile().get_intrinsics())
        return Frame(
            color=_to_rgb(c),
            depth=depth,
            depth_scale_m=scale,
            intrinsics=intr,
            t_s=number[1] / 1000.0,
            frame_number=number[0],
            host_t_s=host_t,
            aligned_depth=aligned,
        )

    def _hand_out(self, frame: Frame) -> Frame:
        """Stamp the number of frames lost since the previous frame handed out."""
        dropped = 0
        if self._last_fn is not None and frame.frame_number > self._last_fn + 1:
            dropped = frame.frame_number - self._last_fn - 1
        if frame.frame_number != self._last_fn:
            self.frames_delivered += 1
        self._last_fn = frame.frame_number
        return dataclasses.replace(frame, dropped_frames=dropped)

    # ------------------------------------------------------------------ reader thread

    def _start_thread(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-reader", daemon=True)
        self._thread.start()

    def _is_eof(self) -> bool:
        return False

    def _run(self) -> None:
        last_frame_t = time.monotonic()
        while not self._stop.is_set():
            try:
                ok, fs = self._pipe.try_wait_for_frames(int(_POLL_S * 1000) * 4)
            except RuntimeError as e:
                with self._cond:
                    self._thread_error = CameraError(f"{self._describe()}: {e}")
                    self._cond.notify_all()
                return
            if not ok:
                if self._is_eof():
                    with self._cond:
                        self._eof = True
                        self._cond.notify_all()
                    return
                if time.monotonic() - last_frame_t > self._timeout_s:
                    with self._cond:
                        self._thread_error = CameraError(
                            f"{self._describe()}: no frame for {self._timeout_s:.1f} s"
                        )
                        self._cond.notify_all()
                    return
                continue
            last_frame_t = host_t = time.monotonic()
            # frames_arrived counts a frameset once it can be read (or once it is set aside):
            # counted before, a reader woken by the count could still be handed the one before
            if self._convert_on_read:
                # keep the frameset as it came: the consumer converts the one it takes, so
                # the frames it skips are never aligned or copied
                c = fs.get_color_frame()
                if not c:
                    self._skipped_incomplete += 1
                    self.frames_arrived += 1
                    continue
                fs.keep()
                item: Any = (fs, host_t, self._number(c))
            else:
                item = self._convert(fs, host_t)
                if item is None:
                    self.frames_arrived += 1
                    continue
            with self._cond:
                self._latest = item
                self._latest_seq += 1
                self.frames_arrived += 1
                self._cond.notify_all()

    @property
    def frames_set_aside(self) -> int:
        """Framesets received but never to be handed out: incomplete ones, and a colour frame
        paired with the depth frame of another instant (seen at the start of playbacks)."""
        return self._skipped_incomplete

    @property
    def newest_frame_number(self) -> int | None:
        """The frame number of the newest frame a read would be handed now (None before the
        first)."""
        item = self._latest
        if item is None:
            return None
        return int(item[2][0]) if isinstance(item, tuple) else int(item.frame_number)

    def _take_latest(self) -> Frame | None:
        """The newest item as a Frame (converted here, in the consumer's thread, when the
        reader keeps framesets); None if it lacks a stream (counted)."""
        item = self._latest
        if not isinstance(item, tuple):
            return item
        frame = self._convert(item[0], item[1], item[2])
        with self._cond:
            if self._latest is item:
                self._latest = frame  # a second read of the same frame does not convert again
        return frame

    def _threaded_read_latest(self) -> Frame | None:
        with self._cond:
            if self._thread_error is not None:
                raise self._thread_error
            if self._latest is None:
                if self._eof:
                    raise self._end_error()
                return None
            self._given_seq = self._latest_seq
        frame = self._take_latest()
        return None if frame is None else self._hand_out(frame)

    def _threaded_read(self, timeout_s: float) -> Frame:
        return self._wait_frame(timeout_s, lambda: True)

    def _wait_frame(self, timeout_s: float, wanted: Callable[[], bool]) -> Frame:
        """The reader thread's newest frame not handed out yet for which ``wanted()`` (called
        under the lock) holds, waiting up to ``timeout_s``; the thread's error or the end of
        the recording as soon as they are known."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._cond:
                while self._latest_seq <= self._given_seq or not wanted():
                    if self._thread_error is not None:
                        raise self._thread_error
                    if self._eof:
                        raise self._end_error()
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise FrameTimeout(
                            f"{self._describe()}: no frame within {timeout_s:.1f} s")
                    self._cond.wait(left)
                self._given_seq = self._latest_seq
                assert self._latest is not None
            frame = self._take_latest()
            if frame is not None:
                return self._hand_out(frame)

    def read_after(self, t_s: float, timeout_s: float = 2.0) -> Frame:
        """The newest frame that reached the PC at or after ``t_s`` (``time.monotonic()``),
        waiting for one; frames that arrived earlier are passed over (not converted). For a
        consumer that wants a frame as soon as it comes (the phase-locked controller tick,
        runtime/controller/phase.py). Frame-by-frame playback: the next frame (``read``)."""
        if self._thread is None:
            return self.read(timeout_s)
        return self._wait_frame(timeout_s, lambda: _arrival(self._latest) >= t_s)

    def _end_error(self) -> CameraError:
        return EndOfRecording(f"{self._describe()}: end of recording")


def _arrival(item: Any) -> float:
    """When a reader thread's item (a Frame, or a kept frameset with its arrival) came."""
    return item[1] if isinstance(item, tuple) else item.host_t_s


class RealSenseCamera(_PipelineCamera):
    """A live RealSense (D435i) camera."""

    name = "realsense"

    def __init__(self, cfg: RealSenseCameraConfig) -> None:
        cfg.validate()
        super().__init__(cfg.align_depth_to_color, cfg.enable_depth, cfg.timeout_s,
                         cfg.depth_alignment, cfg.convert_on_read)
        self.cfg = cfg

    def _describe(self) -> str:
        return f"RealSense {self.cfg.serial or '(first device)'}"

    def rs_config(self) -> Any:
        """The ``rs.config`` this camera starts its pipeline with (for inspection/tests)."""
        c = self.cfg
        rc = rs.config()
        if c.serial:
            rc.enable_device(c.serial)
        rc.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
        if c.enable_depth:
            rc.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        if c.record_to:
            Path(c.record_to).parent.mkdir(parents=True, exist_ok=True)
            rc.enable_record_to_file(c.record_to)
        return rc

    def connect(self) -> None:
        if self._pipe is not None:
            return
        c = self.cfg
        devices = rs.context().query_devices()
        serials = []
        for d in devices:
            try:
                serials.append(d.get_info(rs.camera_info.serial_number))
            except RuntimeError:
                serials.append("?")
        if not serials:
            raise CameraError(
                "RealSense: no device connected (pyrealsense2 lists none; check the USB 3 "
                "cable, udev rules and that libusb-1.0 is installed)"
            )
        if c.serial and c.serial not in serials:
            raise CameraError(
                f"RealSense: camera.serial {c.serial!r} not connected (found {serials})"
            )
        pipe = rs.pipeline()
        try:
            profile = pipe.start(self.rs_config())
        except RuntimeError as e:
            raise CameraError(
                f"{self._describe()}: cannot start {c.width}x{c.height} @ {c.fps} fps "
                f"(camera.width/height/fps): {e}"
            ) from None
        self._pipe = pipe
        try:
            self._apply_options(profile)
            self._after_start(profile)
            for _ in range(c.warmup_frames):
                pipe.wait_for_frames(int(c.timeout_s * 1000))
        except BaseException:
            self.disconnect()
            raise
        self._start_thread()

    def _apply_options(self, profile: Any) -> None:
        c = self.cfg
        dev = profile.get_device()
        for sensor in dev.query_sensors():
            if sensor.is_color_sensor():
                if sensor.supports(rs.option.enable_auto_exposure):
                    sensor.set_option(rs.option.enable_auto_exposure, float(c.enable_auto_exposure))
                if sensor.supports(rs.option.auto_exposure_priority):
                    sensor.set_option(
                        rs.option.auto_exposure_priority, float(c.auto_exposure_priority)
                    )
            if sensor.is_depth_sensor() and c.emitter_enabled is not None:
                if sensor.supports(rs.option.emitter_enabled):
                    sensor.set_option(rs.option.emitter_enabled, float(c.emitter_enabled))

    def read(self, timeout_s: float = 2.0) -> Frame:
        self._need_connected()
        return self._threaded_read(timeout_s)

    def read_latest(self) -> Frame | None:
        self._need_connected()
        return self._threaded_read_latest()

    def _need_connected(self) -> None:
        if self._pipe is None:
            from drivers.base import DeviceNotConnectedError

            raise DeviceNotConnectedError(f"{self._describe()}: not connected")


class PlaybackCamera(_PipelineCamera):
    """Playback of a ``.db3`` / ``.bag`` recording, real-time or frame by frame."""

    name = "playback"

    def __init__(self, cfg: PlaybackCameraConfig) -> None:
        cfg.validate()
        super().__init__(cfg.align_depth_to_color, cfg.require_depth, cfg.timeout_s,
                         cfg.depth_alignment, cfg.convert_on_read and cfg.real_time, cfg.loop)
        self.cfg = cfg
        self.info: RecordingInfo | None = None
        self._playback: Any = None
        self._queue: queue.Queue | None = None
        self._prefetcher: threading.Thread | None = None
        self._final: BaseException | None = None

    def _describe(self) -> str:
        return str(self.cfg.path)

    @property
    def frames_recorded(self) -> int | None:
        """Colour frames in the file (.db3), or None if unknown (.bag)."""
        return None if self.info is None else self.info.n_color_frames

    def connect(self) -> None:
        if self._pipe is not None:
            return
        self.info = inspect_recording(self.cfg.path, verify=self.cfg.verify)
        pipe = rs.pipeline()
        rc = rs.config()
        try:
            rc.enable_device_from_file(str(self.cfg.path), repeat_playback=self.cfg.loop)
            profile = pipe.start(rc)
        except RuntimeError as e:
            raise RecordingError(f"{self.cfg.path}: cannot play the recording: {e}") from None
        self._pipe = pipe
        try:
            self._playback = profile.get_device().as_playback()
            self._playback.set_real_time(bool(self.cfg.real_time))
            self._after_start(profile)
        except RuntimeError as e:
            self.disconnect()
            raise RecordingError(f"{self.cfg.path}: cannot play the recording: {e}") from None
        except BaseException:
            self.disconnect()
            raise
        self._final = None
        if self.cfg.real_time:
            self._start_thread()
        elif self.cfg.prefetch_frames > 0:
            self._start_prefetch()

    def reopen(self) -> None:
        """Stop the playback and start it again **from the beginning of the file** (frame
        numbers and timestamps start again too; the tracker restarts its filter on a reopen).
        Restarting is what the reopen of a live camera amounts to (a new stream), and needs
        no seek in the file (resuming where it stopped is not done)."""
        super().reopen()

    def _is_eof(self) -> bool:
        return self._playback is not None and (
            self._playback.current_status() == rs.playback_status.stopped
        )

    def _end_error(self) -> CameraError:
        if self.frames_delivered == 0:
            return RecordingError(
                f"{self.cfg.path}: no frame could be decoded (corrupt recording: the file "
                f"holds {self.frames_recorded} colour frames)"
            )
        rec = self.frames_recorded
        if not self.cfg.real_time and self._stopped_early():
            # pyrealsense2 stops a playback silently at a frame it cannot decode
            of = f" of {rec}" if rec is not None else ""
            assert self.info is not None
            return RecordingError(
                f"{self.cfg.path}: playback stopped after {self.frames_delivered}{of} recorded "
                f"frames, at frame number {self._last_seen_fn} of "
                f"{self.info.last_color_frame_number}: corrupt frame data"
            )
        of = f" of {rec} recorded" if rec is not None else ""
        return EndOfRecording(
            f"{self.cfg.path}: end of recording after {self.frames_delivered} frames{of}"
        )

    def _stopped_early(self) -> bool:
        """The file's last colour frame (its number is in the frames' metadata) never came."""
        last = None if self.info is None else self.info.last_color_frame_number
        return last is not None and (self._last_seen_fn is None or self._last_seen_fn < last)

    def read(self, timeout_s: float | None = None) -> Frame:
        if self._pipe is None:
            raise RecordingError(f"{self.cfg.path}: playback not connected")
        timeout = self.cfg.timeout_s if timeout_s is None else timeout_s
        if self.cfg.real_time:
            return self._threaded_read(timeout)
        if self._queue is not None:
            return self._hand_out(self._from_queue(timeout))
        item = self._fetch(timeout)
        if item is _EOF:
            raise self._end_error()
        return self._hand_out(item)  # type: ignore[arg-type]

    def read_latest(self) -> Frame | None:
        if self._pipe is None:
            raise RecordingError(f"{self.cfg.path}: playback not connected")
        if self.cfg.real_time:
            return self._threaded_read_latest()
        return self.read()

    def disconnect(self) -> None:
        self._stop.set()
        if self._prefetcher is not None:
            while self._prefetcher.is_alive():  # unblock a put() on a full queue
                try:
                    self._queue.get_nowait()  # type: ignore[union-attr]
                except queue.Empty:
                    pass
                self._prefetcher.join(timeout=0.05)
            self._prefetcher = None
        self._queue = None
        super().disconnect()

    # ------------------------------------------------------------------ frame by frame

    def _fetch(self, timeout_s: float) -> Frame | object:
        """The next complete frame from the file, or ``_EOF``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                ok, fs = self._pipe.try_wait_for_frames(int(_POLL_S * 1000))
            except RuntimeError as e:
                raise RecordingError(f"{self.cfg.path}: playback failed: {e}") from None
            if ok:
                frame = self._convert(fs)
                if frame is None:
                    continue  # incomplete frameset: the gap shows in the next frame's number
                return frame
            if self._is_eof():
                return _EOF
            if time.monotonic() > deadline:
                raise RecordingError(
                    f"{self.cfg.path}: no frame within {timeout_s:.1f} s while the playback is "
                    f"{self._playback.current_status()}"
                )

    def _start_prefetch(self) -> None:
        self._queue = queue.Queue(maxsize=max(1, self.cfg.prefetch_frames))
        self._stop.clear()
        self._prefetcher = threading.Thread(
            target=self._prefetch_run, name=f"{self.name}-prefetch", daemon=True
        )
        self._prefetcher.start()

    def _prefetch_run(self) -> None:
        q = self._queue
        assert q is not None
        while not self._stop.is_set():
            try:
                item: object = self._fetch(self.cfg.timeout_s)
            except BaseException as e:  # handed to the consumer, in order
                item = e
            while not self._stop.is_set():
                try:
                    q.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if item is _EOF or isinstance(item, BaseException):
                return

    def _from_queue(self, timeout_s: float) -> Frame:
        if self._final is not None:
            raise self._final
        assert self._queue is not None
        try:
            item = self._queue.get(timeout=timeout_s + self.cfg.timeout_s)
        except queue.Empty:
            raise FrameTimeout(f"{self.cfg.path}: no frame within {timeout_s:.1f} s") from None
        if item is _EOF:
            self._final = self._end_error()
            raise self._final
        if isinstance(item, BaseException):
            self._final = item
            raise item
        return item  # type: ignore[return-value]
