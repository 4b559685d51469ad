"""The camera interface: colour + depth frames with timestamps, from a live RealSense or a file.

A :class:`Camera` is a :class:`drivers.base.Device` (``connect`` / ``disconnect`` / context
manager) that hands out :class:`Frame` objects: an RGB image, the depth image *aligned to the
colour image* (same pixel grid, so ``depth[v, u]`` is the depth under colour pixel ``(u, v)``),
the colour intrinsics, and timestamps. Two ways to read:

- ``read(timeout_s)`` blocks for the *next* frame in order (raises :class:`EndOfRecording` at
  the end of a recording);
- ``read_latest()`` never blocks on a live camera: the newest frame, or ``None`` before the
  first one. Frames a consumer never saw are counted in ``Frame.dropped_frames`` (from gaps in
  the device's frame numbers), so a slow consumer or a lost USB frame is reported, not hidden.

Implementations (one config dataclass each; :func:`make_camera_from_config` builds one and
imports ``pyrealsense2`` only then):

- :class:`RealSenseCameraConfig` -> ``drivers.realsense.pipeline.RealSenseCamera``: a live
  D435i through ``rs.pipeline`` (resolution, fps, auto-exposure priority, optional recording to
  a ``.db3`` file while streaming);
- :class:`PlaybackCameraConfig` -> ``drivers.realsense.pipeline.PlaybackCamera``: a ``.db3``
  (what pyrealsense2 2.59 records) or ``.bag`` (ROS1, older recordings) file, either in real
  time (frames are dropped if the consumer is slow, like a live camera) or frame by frame
  (every frame, in order, as fast as the consumer reads).

Timestamps: ``Frame.t_s`` is the sensor timestamp in seconds (for recordings made by
``sim_backends.synthetic_camera`` it starts at 0); ``Frame.host_t_s`` is ``time.monotonic()``
when the frame reached this process (the clock that :class:`drivers.base.WallClock` uses).
"""

from __future__ import annotations

import os
from pathlib import Path

from drivers.realsense.base import (  # noqa: F401 - the camera's types, re-exported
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


def make_camera_from_config(cfg: CameraConfig) -> Camera:
    """Build the camera for ``cfg`` (imports ``pyrealsense2`` here, not at module import)."""
    if isinstance(cfg, RealSenseCameraConfig):
        cfg.validate()
        from drivers.realsense.pipeline import RealSenseCamera

        return RealSenseCamera(cfg)
    if isinstance(cfg, PlaybackCameraConfig):
        cfg.validate()
        from drivers.realsense.pipeline import PlaybackCamera

        return PlaybackCamera(cfg)
    raise TypeError(f"unknown camera config type {type(cfg).__name__}")


def playback(path: str | os.PathLike[str], real_time: bool = False, **kw: object) -> Camera:
    """Shorthand: a playback camera for ``path``."""
    return make_camera_from_config(
        PlaybackCameraConfig(path=str(Path(path)), real_time=real_time, **kw)  # type: ignore[arg-type]
    )
