"""The human tracker a configuration asks for: :func:`make_tracker_from_config`.

``TrackerConfig.worker`` chooses where the tracker runs: ``"thread"`` in this process
(:func:`drivers.perception.tracker.make_camera_tracker`), ``"process"`` in a worker process
(:class:`drivers.perception.worker.ProcessHumanTracker`, which builds the same tracker in the
child). The choice lives here, above both, so that neither of them imports the other's caller.
"""

from __future__ import annotations

from drivers.base import DeviceError, HumanTracker
from drivers.perception.extrinsics import CameraExtrinsics
from drivers.perception.tracker import TrackerConfig, check_tracker_config, make_camera_tracker


def make_tracker_from_config(cfg: TrackerConfig) -> HumanTracker:
    """Camera, MediaPipe pose and the transform file from ``cfg`` (heavy imports happen here);
    with ``worker = "process"`` all of it in a worker process
    (:class:`drivers.perception.worker.ProcessHumanTracker`)."""
    check_tracker_config(cfg)
    if cfg.worker == "process":
        from drivers.perception.worker import ProcessHumanTracker

        if not cfg.extrinsics_path:
            raise DeviceError("tracker.extrinsics_path: no camera-to-robot transform file "
                              "given")
        CameraExtrinsics.load(cfg.extrinsics_path)  # a bad file fails here, not in the worker
        return ProcessHumanTracker(cfg)
    return make_camera_tracker(cfg)
