"""The camera's types: :class:`Camera` (the interface), :class:`Frame`, the two configs
(:class:`RealSenseCameraConfig`, :class:`PlaybackCameraConfig`) and the errors. What they mean
is in drivers/realsense/camera.py's docstring, which re-exports all of them with the factory
(:func:`drivers.realsense.camera.make_camera_from_config`); they live here so that the
implementations (pipeline.py) and the recording checks (recording.py) use them without
importing the factory that imports them."""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.base import Device, DeviceError
from drivers.perception.extrinsics import CameraIntrinsics


class CameraError(DeviceError):
    """The camera or recording failed; the message names the device or file and the cause."""


class RecordingError(CameraError):
    """A recording file is missing, unreadable, truncated or corrupt (names the file)."""


class FrameTimeout(CameraError):
    """No frame arrived within the time asked for (the camera may recover)."""


class EndOfRecording(CameraError):
    """Frame-by-frame playback reached the end of the file."""


@dataclass(frozen=True)
class Frame:
    """One colour frame with its aligned depth."""

    color: np.ndarray  # (H, W, 3) uint8, RGB
    depth: np.ndarray | None  # (H, W) uint16 in depth units, aligned to color; None if absent
    depth_scale_m: float  # metres per depth unit (0.001 on a D435i by default)
    intrinsics: CameraIntrinsics  # of the colour stream (= of the aligned depth)
    t_s: float  # sensor timestamp, seconds
    frame_number: int  # colour frame number from the device / recording
    host_t_s: float  # time.monotonic() when the frame reached this process
    dropped_frames: int = 0  # frames lost between the previous frame handed out and this one
    # depth aligned only where it is read (drivers.perception.align.PatchAlignedDepth), when
    # the camera aligns patches instead of the whole frame; ``depth`` is then None
    aligned_depth: Any = None

    @property
    def width(self) -> int:
        return int(self.color.shape[1])

    @property
    def height(self) -> int:
        return int(self.color.shape[0])

    @property
    def has_depth(self) -> bool:
        return self.depth is not None or self.aligned_depth is not None

    def depth_m(self) -> np.ndarray:
        """The aligned depth in metres (float32); 0 where the sensor has no measurement."""
        if self.aligned_depth is not None:
            return self.aligned_depth.full()
        if self.depth is None:
            raise CameraError("this frame has no depth image")
        return self.depth.astype(np.float32) * np.float32(self.depth_scale_m)

    def depth_view(self) -> Any:
        """The aligned depth in metres as the tracker reads it: an array, or, when the camera
        aligns patches, an array-like that aligns each slice when it is read (cheaper)."""
        if self.aligned_depth is not None:
            return self.aligned_depth
        return self.depth_m()


class Camera(Device):
    """A colour + depth camera (see the module docstring)."""

    name = "camera"

    @abstractmethod
    def read(self, timeout_s: float = 2.0) -> Frame:
        """The next frame in order; blocks up to ``timeout_s``. Raises :class:`EndOfRecording`
        at the end of a recording and :class:`CameraError` on a timeout or device failure."""

    @abstractmethod
    def read_latest(self) -> Frame | None:
        """The newest frame without blocking (``None`` before the first frame). In
        frame-by-frame playback there is no "newest": this is the next frame, like ``read``."""

    @property
    @abstractmethod
    def intrinsics(self) -> CameraIntrinsics:
        """Colour-stream intrinsics (valid once connected)."""

    @property
    def serial(self) -> str:
        return ""

    def reopen(self) -> None:
        """Close the device and open it again (after a stall or a USB hiccup: the tracker's
        recovery, drivers.perception.tracker). Raises :class:`CameraError` while the device
        is still away (the caller tries again later); the frame counters start afresh."""
        self.disconnect()
        self.connect()


# --------------------------------------------------------------------------- configs


@dataclass(frozen=True)
class RealSenseCameraConfig:
    """A live RealSense (D435i) through ``rs.pipeline``."""

    serial: str = ""  # "" = the first device found
    width: int = 640
    height: int = 480
    fps: int = 30
    enable_depth: bool = True
    align_depth_to_color: bool = True
    # RGB sensor: True lets auto-exposure lower the frame rate in dim light; False keeps the fps
    auto_exposure_priority: bool = False
    enable_auto_exposure: bool = True
    emitter_enabled: bool | None = None  # None = leave the device default
    record_to: str = ""  # if set, also record the streams to this .db3 file
    warmup_frames: int = 0  # frames to discard after start (auto-exposure settling)
    timeout_s: float = 5.0  # a wait longer than this for a frame is a device failure
    # "frame": rs.align on the whole frame (``Frame.depth``); "patches": align only the depth
    # that is read (``Frame.aligned_depth``, drivers.perception.align; the tracker's choice on
    # the cell, ~5 ms less per frame; streams with lens distortion are aligned whole)
    depth_alignment: str = "frame"
    # True: a frame is converted (aligned, copied) only when the consumer takes it, so frames
    # it skips cost nothing; False: every frame as it arrives (the behaviour before)
    convert_on_read: bool = True

    def validate(self) -> None:
        _check_positive("camera.width", self.width)
        _check_positive("camera.height", self.height)
        _check_positive("camera.fps", self.fps)
        _check_alignment(self.depth_alignment)
        if self.record_to and not self.record_to.endswith(".db3"):
            raise CameraError(
                f"camera.record_to: {self.record_to!r}: pyrealsense2 2.59 records .db3 files "
                "only; use a .db3 name"
            )


@dataclass(frozen=True)
class PlaybackCameraConfig:
    """Playback of a ``.db3`` or ``.bag`` recording."""

    path: str = ""
    real_time: bool = False  # False: every frame in order; True: paced, drops if slow
    align_depth_to_color: bool = True
    require_depth: bool = True  # framesets without a depth frame are skipped (and counted)
    timeout_s: float = 5.0
    verify: bool = True  # check a .db3 file's integrity (SQLite) before playing it
    # frame by frame: decode + align up to this many frames ahead in a thread (0: no thread)
    prefetch_frames: int = 2
    depth_alignment: str = "frame"  # as RealSenseCameraConfig
    convert_on_read: bool = True  # real time: as RealSenseCameraConfig
    # real time: play the file again and again, as one continuous stream (frame numbers and
    # timestamps go on counting across the restarts), for runs longer than the recording
    loop: bool = False

    def validate(self) -> None:
        if not self.path:
            raise RecordingError("camera.path: no recording file given")
        _check_alignment(self.depth_alignment)
        if self.loop and not self.real_time:
            raise RecordingError("camera.loop: only real-time playback can loop")


CameraConfig = RealSenseCameraConfig | PlaybackCameraConfig


def _check_alignment(v: str) -> None:
    if v not in ("patches", "frame"):
        raise CameraError(f"camera.depth_alignment: expected 'patches' or 'frame', got {v!r}")


def _check_positive(key: str, v: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise CameraError(f"{key}: expected an integer > 0, got {v!r}")
