"""2D body landmarks from a colour image: the pose-estimator interface and MediaPipe Pose.

:class:`PoseEstimator` turns an RGB image into a :class:`Pose2D` (33 BlazePose landmarks in
*pixels* of that image, with MediaPipe's per-landmark visibility), or ``None`` when it finds no
person. :class:`MediaPipePoseEstimator` runs ``mediapipe.solutions.pose.Pose`` from
mediapipe 0.10.21 with ``model_complexity=1``: the only landmark model that wheel ships
(``pose_landmark_full.tflite``), so nothing is downloaded at run time; complexities 0 and 2
would try to download a model and fail offline, so they are refused with a clear error.

In video mode (``static_image_mode=False``, the default) MediaPipe detects a person once and
then follows that person's region from frame to frame; it only runs the detector again when
the tracked person is lost. That is what the tracker's "one operator" policy builds on
(see ``drivers.perception.tracker``). MediaPipe's own landmark smoothing is off by default:
the tracker filters the 3D centroid with real timestamps instead (MediaPipe's solution API
assumes 30 fps frame spacing).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# BlazePose landmark indices used here (the person's left/right, not the image's).
NOSE = 0
LEFT_SHOULDER = 11
RIGHT_SHOULDER = 12
LEFT_HIP = 23
RIGHT_HIP = 24
N_LANDMARKS = 33
TORSO_LANDMARKS = {
    "left_shoulder": LEFT_SHOULDER,
    "right_shoulder": RIGHT_SHOULDER,
    "left_hip": LEFT_HIP,
    "right_hip": RIGHT_HIP,
}


class PoseEstimatorError(RuntimeError):
    """The pose estimator cannot run (bad configuration, missing model file)."""


@dataclass(frozen=True)
class Pose2D:
    """Landmarks of one person in image pixels."""

    landmarks_px: np.ndarray  # (33, 2) x (column), y (row) in pixels; may lie outside the image
    visibility: np.ndarray  # (33,) MediaPipe's visibility in [0, 1]
    image_size: tuple[int, int]  # (width, height) of the image they refer to
    world_m: np.ndarray | None = None  # (33, 3) MediaPipe's metric landmarks (hip-centred)

    def in_image(self, idx: int, margin_px: float = 0.0) -> bool:
        x, y = self.landmarks_px[idx]
        w, h = self.image_size
        return bool(margin_px <= x < w - margin_px and margin_px <= y < h - margin_px)


class PoseEstimator(ABC):
    """Image -> landmarks of (at most) one person. A context manager; ``close`` frees it."""

    @abstractmethod
    def estimate(self, rgb: np.ndarray) -> Pose2D | None:
        """Landmarks of the person in ``rgb`` ((H, W, 3) uint8), or ``None``."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any tracking state (the next image is treated as a new sequence)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources."""

    def __enter__(self) -> PoseEstimator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class MediaPipePoseConfig:
    model_complexity: int = 1  # only 1 ships with mediapipe 0.10.21 (see module docstring)
    static_image_mode: bool = False  # False: detect once, then track the person's region
    smooth_landmarks: bool = False
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5


def _shipped_landmark_model() -> Path:
    import mediapipe

    root = Path(mediapipe.__file__).parent
    return root / "modules" / "pose_landmark" / "pose_landmark_full.tflite"


class MediaPipePoseEstimator(PoseEstimator):
    """MediaPipe Pose (BlazePose GHUM "full" model), offline."""

    def __init__(self, cfg: MediaPipePoseConfig | None = None) -> None:
        self.cfg = cfg or MediaPipePoseConfig()
        if self.cfg.model_complexity != 1:
            raise PoseEstimatorError(
                f"pose.model_complexity: {self.cfg.model_complexity} needs a model that "
                "mediapipe 0.10.21 does not ship (it would be downloaded at run time); use 1"
            )
        for key in ("min_detection_confidence", "min_tracking_confidence"):
            v = getattr(self.cfg, key)
            if not 0.0 <= v <= 1.0:
                raise PoseEstimatorError(f"pose.{key}: expected a value in [0, 1], got {v}")
        model = _shipped_landmark_model()
        if not model.exists():
            raise PoseEstimatorError(
                f"{model}: MediaPipe's pose landmark model is missing; install "
                "mediapipe==0.10.21, which ships it"
            )
        self._pose: Any = None
        self._open()

    def _open(self) -> None:
        import mediapipe as mp

        c = self.cfg
        self._pose = mp.solutions.pose.Pose(
            static_image_mode=c.static_image_mode,
            model_complexity=c.model_complexity,
            smooth_landmarks=c.smooth_landmarks,
            enable_segmentation=False,
            min_detection_confidence=c.min_detection_confidence,
            min_tracking_confidence=c.min_tracking_confidence,
        )

    def estimate(self, rgb: np.ndarray) -> Pose2D | None:
        if self._pose is None:
            raise PoseEstimatorError("MediaPipe pose estimator is closed")
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        h, w = rgb.shape[:2]
        res = self._pose.process(rgb)
        if res.pose_landmarks is None:
            return None
        lm = res.pose_landmarks.landmark
        xy = np.array([[p.x * w, p.y * h] for p in lm], dtype=float)
        vis = np.array([p.visibility for p in lm], dtype=float)
        world = None
        if res.pose_world_landmarks is not None:
            world = np.array([[p.x, p.y, p.z] for p in res.pose_world_landmarks.landmark])
        return Pose2D(xy, vis, (w, h), world)

    def reset(self) -> None:
        self.close()
        self._open()

    def close(self) -> None:
        if self._pose is not None:
            self._pose.close()
            self._pose = None
