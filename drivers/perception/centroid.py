"""The operator's torso centre in 3D, from 2D landmarks and the aligned depth image.

**What "the centroid" is.** ``x_h`` is the *torso centre*: the midpoint between the
shoulder-joint midpoint ``S`` and the hip-joint midpoint ``H``. A depth camera sees the body's
surface, not its joints, so every surface point is moved ``surface_offset_m`` further along its
viewing ray (the joints are that far behind the skin and clothes the camera sees).

- Shoulders and hips usable: ``C = (S + H) / 2``.
- Hips not usable (out of the image, low visibility, hidden behind a bench so that their depth
  belongs to something else, or no depth there): ``C = S - torso_half_length_m * up``, where
  ``up`` is the robot base's +z axis seen from the camera (so "down" is gravity, whatever the
  camera's tilt). With the default 0.25 m (half an adult's shoulder-to-hip distance) the two
  cases agree for an upright person, so the centroid does not jump when the hips come into
  view. Confidence is multiplied by ``extrapolation_confidence``.
- Only one shoulder has depth (a hole at the other): the 2D shoulder midpoint is deprojected
  at that shoulder's depth; confidence multiplied by ``one_shoulder_confidence``.
- No shoulder usable: no centroid (the hips alone do not say where the torso is going when the
  person bends), and the reason says why.

**Which landmarks are usable.** A landmark is *in view* when MediaPipe's visibility is at least
``min_visibility`` and it lies inside the image; its depth comes from
:func:`drivers.perception.depth.sample_depth` (median over a patch, holes and outliers
rejected; ``None`` when the patch is mostly holes). Depths must agree: the reference is the
depth at the 2D shoulder midpoint (on the chest for a person facing the camera) or else the
median shoulder depth, and a landmark more than ``torso_depth_tolerance_m`` away from it is
dropped (a shoulder patch on the wall behind, a hip far off). The hips are also dropped when
the depth along the torso's midline, from the shoulder midpoint to the hip midpoint, steps by
more than a body surface can (``midline_step_m`` / ``midline_step_rel``): something is in front
of the lower torso (a bench, a box, an arm), and MediaPipe's hips are then a guess on that
object. And they are dropped when the 3D shoulder-to-hip distance is not an adult's
(``torso_length_range_m``): MediaPipe, shown an upper body whose lower part is hidden, may fit
a smaller whole body and put the "hips" just above the occluder. Measured on the synthetic
scenes with a cart in front of the hips: MediaPipe reports the hips as visible (on the cart or
just above it); accepting them put the centroid 14-27 cm off, rejecting them leaves
MediaPipe's shoulder error (a few cm upwards).

**Confidence** in [0, 1]: mean MediaPipe visibility of the landmarks used x the mean valid
fraction of their depth patches (scaled so that >= 60 % valid counts as 1) x the factors above.
It is a ranking heuristic, not a probability.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.perception.depth import (
    DepthSample,
    DepthSamplingConfig,
    deproject,
    patch_bounds,
    sample_depth,
)
from drivers.perception.extrinsics import CameraIntrinsics
from drivers.perception.pose import (
    LEFT_HIP,
    LEFT_SHOULDER,
    RIGHT_HIP,
    RIGHT_SHOULDER,
    Pose2D,
)


@dataclass(frozen=True)
class TorsoConfig:
    min_visibility: float = 0.5
    edge_margin_px: float = 1.0
    torso_depth_tolerance_m: float = 0.35
    torso_half_length_m: float = 0.25
    surface_offset_m: float = 0.08
    extrapolation_confidence: float = 0.8
    # occlusion test between shoulders and hips: depth sampled at this many points along the
    # midline may not step by more than max(midline_step_m, midline_step_rel * depth)
    midline_samples: int = 6
    midline_step_m: float = 0.12
    midline_step_rel: float = 0.06
    # shoulder-midpoint to hip-midpoint distance an adult can have (3D, so bending is fine)
    torso_length_range_m: tuple[float, float] = (0.42, 0.75)
    one_shoulder_confidence: float = 0.6
    depth: DepthSamplingConfig = field(default_factory=DepthSamplingConfig)
    # patch radius as a fraction of the image width (None: use depth.patch_radius_px as is)
    patch_radius_frac: float | None = 0.007


@dataclass(frozen=True)
class TorsoMeasurement:
    """One frame's torso measurement in the camera frame, or why there is none."""

    centroid_camera_m: np.ndarray | None
    confidence: float
    method: str  # "shoulders+hips", "shoulders", "one_shoulder", or "none"
    reason: str = ""  # why there is no centroid (method "none")
    points_camera_m: dict[str, np.ndarray] = field(default_factory=dict)  # joints used
    rejected: dict[str, str] = field(default_factory=dict)  # landmark -> why it was not used

    @property
    def ok(self) -> bool:
        return self.centroid_camera_m is not None


_NAMES = {
    "left_shoulder": LEFT_SHOULDER,
    "right_shoulder": RIGHT_SHOULDER,
    "left_hip": LEFT_HIP,
    "right_hip": RIGHT_HIP,
}


def _behind_surface(p: np.ndarray, offset_m: float) -> np.ndarray:
    n = float(np.linalg.norm(p))
    return p if n == 0 else p + offset_m * p / n


def _midline_step(
    pose: Pose2D,
    depth_m: np.ndarray,
    dcfg: DepthSamplingConfig,
    cfg: TorsoConfig,
    hip_depths: list[float],
) -> float | None:
    """The largest depth step along the torso's midline (shoulder midpoint -> hip midpoint, then
    to each hip landmark's own depth), if it is larger than a continuous body surface allows
    (something in front of the body), else None. Points without depth are skipped."""
    s = pose.landmarks_px[[LEFT_SHOULDER, RIGHT_SHOULDER]].mean(axis=0)
    h = pose.landmarks_px[[LEFT_HIP, RIGHT_HIP]].mean(axis=0)
    zs = []
    for f in np.linspace(0.0, 1.0, cfg.midline_samples):
        u, v = s + f * (h - s)
        smp = sample_depth(depth_m, float(u), float(v), dcfg)
        if smp is not None:
            zs.append(smp.z_m)
    if not zs:
        return None
    steps = [(b - a, a) for a, b in zip(zs[:-1], zs[1:], strict=True)]
    steps += [(z - zs[-1], zs[-1]) for z in hip_depths]
    worst = None
    for dz, z in steps:
        if abs(dz) > max(cfg.midline_step_m, cfg.midline_step_rel * z):
            if worst is None or abs(dz) > abs(worst):
                worst = dz
    return worst


def _usable_2d(pose: Pose2D, idx: int, cfg: TorsoConfig) -> bool:
    return bool(pose.visibility[idx] >= cfg.min_visibility
                and pose.in_image(idx, cfg.edge_margin_px))


def _patches(pose: Pose2D, shape: tuple[int, ...], cfg: TorsoConfig,
             dcfg: DepthSamplingConfig) -> list[tuple[int, int, int, int]]:
    """Every depth patch :func:`measure_torso` may read for ``pose`` (the landmarks in view,
    the shoulder midpoint and, with both hips in view, the midline), computed as
    :func:`sample_depth` will, so that an aligned-depth view can align them in one pass."""
    pts = [pose.landmarks_px[i] for i in _NAMES.values() if _usable_2d(pose, i, cfg)]
    if _usable_2d(pose, LEFT_SHOULDER, cfg) and _usable_2d(pose, RIGHT_SHOULDER, cfg):
        s = pose.landmarks_px[[LEFT_SHOULDER, RIGHT_SHOULDER]].mean(axis=0)
        pts.append(s)
        if _usable_2d(pose, LEFT_HIP, cfg) and _usable_2d(pose, RIGHT_HIP, cfg):
            h = pose.landmarks_px[[LEFT_HIP, RIGHT_HIP]].mean(axis=0)
            pts += [s + f * (h - s) for f in np.linspace(0.0, 1.0, cfg.midline_samples)]
    boxes = (patch_bounds(shape, float(p[0]), float(p[1]), dcfg.patch_radius_px) for p in pts)
    return [b for b in boxes if b is not None]


def measure_torso(
    pose: Pose2D,
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    up_camera: np.ndarray | None = None,
    cfg: TorsoConfig | None = None,
) -> TorsoMeasurement:
    """Torso centre of ``pose`` in the camera frame (see the module docstring).

    ``depth_m`` is the depth aligned to the image the landmarks refer to; ``up_camera`` is the
    robot base's +z axis in camera coordinates (default: image up, ``(0, -1, 0)``)."""
    cfg = cfg or TorsoConfig()
    up = np.array([0.0, -1.0, 0.0]) if up_camera is None else np.asarray(up_camera, float)
    up = up / np.linalg.norm(up)
    dcfg = cfg.depth
    if cfg.patch_radius_frac is not None:
        r = max(2, int(round(cfg.patch_radius_frac * depth_m.shape[1])))
        dcfg = DepthSamplingConfig(**{**dcfg.__dict__, "patch_radius_px": r})
    prefetch = getattr(depth_m, "prefetch", None)  # drivers.perception.align
    if prefetch is not None:
        prefetch(_patches(pose, depth_m.shape, cfg, dcfg))

    rejected: dict[str, str] = {}
    samples: dict[str, DepthSample] = {}
    for name, idx in _NAMES.items():
        if pose.visibility[idx] < cfg.min_visibility:
            rejected[name] = f"visibility {pose.visibility[idx]:.2f} < {cfg.min_visibility}"
            continue
        if not pose.in_image(idx, cfg.edge_margin_px):
            rejected[name] = "outside the image"
            continue
        u, v = pose.landmarks_px[idx]
        s = sample_depth(depth_m, u, v, dcfg)
        if s is None:
            rejected[name] = "no valid depth in the patch"
            continue
        samples[name] = s

    shoulders_2d_ok = all(
        pose.visibility[i] >= cfg.min_visibility and pose.in_image(i, cfg.edge_margin_px)
        for i in (LEFT_SHOULDER, RIGHT_SHOULDER)
    )
    mid_px = pose.landmarks_px[[LEFT_SHOULDER, RIGHT_SHOULDER]].mean(axis=0)
    mid_sample = sample_depth(depth_m, mid_px[0], mid_px[1], dcfg) if shoulders_2d_ok else None

    sh_names = [n for n in ("left_shoulder", "right_shoulder") if n in samples]
    if mid_sample is not None:
        z_ref = mid_sample.z_m
    elif sh_names:
        z_ref = float(np.median([samples[n].z_m for n in sh_names]))
    else:
        reason = "no shoulder in view" if not shoulders_2d_ok else "no depth at the shoulders"
        return TorsoMeasurement(None, 0.0, "none", reason, rejected=rejected)

    for name in list(samples):
        dz = samples[name].z_m - z_ref
        if abs(dz) > cfg.torso_depth_tolerance_m:
            rejected[name] = f"depth {samples[name].z_m:.2f} m is {dz:+.2f} m off the torso"
            del samples[name]

    def joint(name: str) -> np.ndarray:
        u, v = pose.landmarks_px[_NAMES[name]]
        p = deproject(intr, float(u), float(v), samples[name].z_m)
        return _behind_surface(p, cfg.surface_offset_m)

    pts = {name: joint(name) for name in samples}
    sh = [n for n in ("left_shoulder", "right_shoulder") if n in pts]
    hips = [n for n in ("left_hip", "right_hip") if n in pts]
    factor = 1.0
    if len(sh) == 2:
        S = (pts["left_shoulder"] + pts["right_shoulder"]) / 2.0
        method = "shoulders"
    elif shoulders_2d_ok and (sh or mid_sample is not None):
        z = samples[sh[0]].z_m if sh else mid_sample.z_m  # type: ignore[union-attr]
        S = _behind_surface(
            deproject(intr, float(mid_px[0]), float(mid_px[1]), z), cfg.surface_offset_m
        )
        factor *= cfg.one_shoulder_confidence
        method = "one_shoulder"
    else:
        return TorsoMeasurement(
            None, 0.0, "none", "shoulders without consistent depth", pts, rejected
        )
    if len(hips) == 2 and method == "shoulders":
        step = _midline_step(pose, depth_m, dcfg, cfg, [samples[n].z_m for n in hips])
        if step is not None:
            for n in hips:
                rejected[n] = f"occluded: depth steps by {step:+.2f} m between shoulders and hips"
                del pts[n]
            hips = []
    if len(hips) == 2 and method == "shoulders":
        length = float(np.linalg.norm((pts["left_hip"] + pts["right_hip"]) / 2.0 - S))
        lo, hi = cfg.torso_length_range_m
        if not lo <= length <= hi:
            for n in hips:
                rejected[n] = f"implausible torso: shoulders to hips {length:.2f} m"
                del pts[n]
            hips = []
    if len(hips) == 2 and method == "shoulders":
        H = (pts["left_hip"] + pts["right_hip"]) / 2.0
        C = (S + H) / 2.0
        method = "shoulders+hips"
        used = sh + hips
    else:
        C = S - cfg.torso_half_length_m * up
        if method == "shoulders":
            factor *= cfg.extrapolation_confidence
        used = sh
    vis = [float(pose.visibility[_NAMES[n]]) for n in used] or [
        float(pose.visibility[[LEFT_SHOULDER, RIGHT_SHOULDER]].mean())
    ]
    fr = [samples[n].valid_fraction for n in used] or [mid_sample.valid_fraction]  # type: ignore[union-attr]
    conf = float(np.mean(vis)) * min(1.0, float(np.mean(fr)) / 0.6) * factor
    return TorsoMeasurement(C, float(np.clip(conf, 0.0, 1.0)), method, "", pts, rejected)
