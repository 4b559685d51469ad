"""Synthetic RealSense recordings of a person at known 3D positions (ground truth for tests).

``write_recording`` renders colour + depth frames of a scene and records them with
``rs.software_device`` + ``rs.recorder`` into a ``.db3`` file that the real pyrealsense2
playback (``drivers.realsense``) reads like a file recorded from a D435i. The scene:

- a textured back wall (``wall_z_m`` in front of the camera), with a patch of invalid depth;
- zero or more *people*: the real photograph ``skimage.data.astronaut()`` cut out along a
  hand-traced silhouette (:data:`ASTRONAUT_SILHOUETTE_PX`), placed as a flat, upright billboard
  facing the camera. Its scale is metric: the hand-annotated shoulder joints
  (:data:`ASTRONAUT_SHOULDERS_PX`) are :data:`SHOULDER_WIDTH_M` apart;
- optionally, in front of each person, a box ("cart") hiding the photo's lower part. The
  photograph ends at the chest, so a scene should let the body run off the image's lower edge
  (``PersonTruth.bottom_edge_row_px >= height``), as :data:`DEFAULT_T_BASE_CAMERA` does at the
  usual distances: a visible cut edge, or the cart, make MediaPipe fit a smaller full body and
  misplace the shoulders by 4-10 cm (measured).

Where a person is, is given by the **torso centre** ``C`` in the robot base frame. The body
model that links ``C`` to the pixels is the one ``drivers.perception.centroid`` assumes:
the shoulder-joint midpoint ``S`` is ``TORSO_HALF_LENGTH_M`` above ``C`` (along base +z), and
the body surface that the depth camera sees at the shoulders is ``SURFACE_OFFSET_M`` in front of
``S`` along the viewing ray. The billboard is placed so that the annotated shoulder midpoint of
the photo lands on that surface point, at that depth. Because the synthetic person is built on
the tracker's own body model, tests against this truth check the measurement chain (MediaPipe
landmarks, depth sampling, alignment, deprojection, the transform, the filter), not whether
0.25 m and 0.08 m suit a given operator; the hand annotation itself is good to about +-10 photo
pixels (+-2 cm).

The depth image is rendered *in the depth camera* (its own intrinsics, ``baseline_m`` to the
colour camera, like a D435i), so playback's ``rs.align`` has real work to do. Depth noise is
proportional to depth; random pixels are invalid (0). Per frame one can also punch depth holes
at the shoulders or over the whole person, drop the frame (its number is skipped, as when USB
loses a frame), or show nobody.

Timestamps start at 0 and the first frames written are throw-away background frames (numbers
0 .. :data:`LEAD_IN_FRAMES` - 1), because pyrealsense2 playback sometimes loses the first
framesets of a recording; the frames described by the caller are numbered from
:data:`LEAD_IN_FRAMES` on (``RecordingTruth.frames`` has their numbers).

The returned :class:`RecordingTruth` (also written next to the recording as
``<name>.truth.json``) gives, per frame number, each person's true torso centre in the base and
camera frames. From the shell: ``python -m sim_backends.synthetic_camera OUT.db3 --scene walk
--frames 90 --extrinsics-out camera_to_robot.json`` (see ``--help``).
"""

from __future__ import annotations

import gc
import json
import os
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.perception.extrinsics import CameraExtrinsics, CameraIntrinsics

# --------------------------------------------------------------------------- the person model

#: Half the distance from the shoulder-joint midpoint to the hip-joint midpoint (adult ~0.5 m).
TORSO_HALF_LENGTH_M = 0.25
#: Distance from the body surface at the shoulders (what depth sees) to the shoulder joints.
SURFACE_OFFSET_M = 0.08
#: Distance between the two shoulder joints of the synthetic person (biacromial width).
SHOULDER_WIDTH_M = 0.38

#: Hand-annotated shoulder joints in the 512x512 astronaut photo (x, y pixels): the person's
#: right shoulder (image left) and left shoulder (image right). Judged by eye from the suit's
#: outline, +-10 px; MediaPipe's own estimate on the plain photo is within ~12 px of these.
ASTRONAUT_SHOULDERS_PX = ((100.0, 252.0), (318.0, 262.0))

#: Hand-traced outline of the astronaut (head, suit and the helmet she holds) in photo pixels.
ASTRONAUT_SILHOUETTE_PX = (
    (222, 14), (255, 18), (280, 30), (293, 48), (300, 70), (300, 92), (294, 112), (284, 126),
    (268, 136), (262, 148), (285, 160), (298, 178), (303, 200), (303, 225), (320, 240),
    (340, 255), (352, 275), (360, 310), (366, 345), (395, 342), (440, 348), (478, 368),
    (498, 400), (506, 450), (511, 511), (18, 511), (18, 420), (24, 340), (34, 295), (52, 258),
    (80, 232), (108, 214), (112, 195), (120, 175), (135, 160), (160, 150), (186, 140),
    (176, 128), (164, 116), (156, 95), (155, 70), (162, 42), (185, 22),
)  # fmt: skip


@lru_cache(maxsize=1)
def _astronaut() -> tuple[np.ndarray, np.ndarray]:
    """(photo RGB uint8, silhouette mask float32 in [0, 1]) of the astronaut."""
    from skimage import data

    photo = np.ascontiguousarray(data.astronaut())
    mask = np.zeros(photo.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.array(ASTRONAUT_SILHOUETTE_PX, np.int32)], 255, lineType=cv2.LINE_AA)
    return photo, mask.astype(np.float32) / 255.0


def _photo_metres_per_px() -> float:
    (ax, ay), (bx, by) = ASTRONAUT_SHOULDERS_PX
    return SHOULDER_WIDTH_M / float(np.hypot(bx - ax, by - ay))


# --------------------------------------------------------------------------- camera and scene


@dataclass(frozen=True)
class SyntheticCameraSpec:
    """The simulated D435i: colour and depth streams at the same resolution and rate."""

    width: int = 640
    height: int = 480
    fps: int = 30
    color_hfov_deg: float = 55.0  # D435i RGB at 4:3 (640x480): fx ~ 615 px
    depth_hfov_deg: float = 79.5  # D435i depth at 640x480: fx ~ 385 px
    baseline_m: float = 0.015  # depth origin -> colour camera, along +x
    depth_units_m: float = 0.001
    serial: str = "SYNTH-D435I-0001"

    def _intr(self, hfov_deg: float) -> CameraIntrinsics:
        f = (self.width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return CameraIntrinsics(
            self.width, self.height, float(f), float(f),
            (self.width - 1) / 2.0, (self.height - 1) / 2.0, "brown_conrady", (0, 0, 0, 0, 0),
        )  # fmt: skip

    def color_intrinsics(self) -> CameraIntrinsics:
        return self._intr(self.color_hfov_deg)

    def depth_intrinsics(self) -> CameraIntrinsics:
        return self._intr(self.depth_hfov_deg)


def look_at(eye_m: Any, target_m: Any, up: Any = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_base_camera of a camera at ``eye_m`` looking at ``target_m`` (optical frame: x right,
    y down, z forward), with the image upright with respect to ``up``."""
    eye, target, up_v = (np.asarray(v, dtype=float) for v in (eye_m, target_m, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up_v)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


#: A camera 2.3 m in front of the robot base and 1.05 m above it, looking horizontally back at
#: the cell. It sees an operator's upper body: for a person 1.7-2.4 m away (torso centre 0.25 m
#: above the base) the image's lower edge cuts the body between chest and waist.
DEFAULT_T_BASE_CAMERA = look_at([2.3, 0.0, 1.05], [0.0, 0.0, 1.05])


@dataclass(frozen=True)
class Person:
    """One synthetic person: torso centre in the robot base frame."""

    torso_centre_base_m: tuple[float, float, float]
    mirrored: bool = False  # flip the photograph left-right (a different-looking second person)


@dataclass(frozen=True)
class FrameSpec:
    """What one frame shows."""

    people: tuple[Person, ...] = ()
    holes_at_shoulders: bool = False  # no depth in a disc around each shoulder joint
    no_depth_on_people: bool = False  # no depth anywhere on the people (seen in colour only)
    drop: bool = False  # the frame is lost: its number is skipped, nothing is written


@dataclass
class PersonTruth:
    torso_centre_base_m: np.ndarray
    torso_centre_camera_m: np.ndarray
    shoulder_mid_camera_m: np.ndarray  # shoulder-joint midpoint
    shoulders_px: np.ndarray  # (2, 2) colour pixels of the annotated shoulder joints
    depth_m: float  # depth of the billboard
    bottom_edge_row_px: float = 0.0  # image row of the photograph's lower edge


@dataclass
class FrameTruth:
    frame_number: int
    t_s: float
    people: list[PersonTruth]
    dropped: bool = False


@dataclass
class RecordingTruth:
    path: str
    spec: SyntheticCameraSpec
    extrinsics: CameraExtrinsics
    frames: list[FrameTruth] = field(default_factory=list)

    def by_frame_number(self) -> dict[int, FrameTruth]:
        return {f.frame_number: f for f in self.frames}

    def to_dict(self) -> dict[str, Any]:
        return {
            "recording": self.path,
            "camera": {
                "width": self.spec.width, "height": self.spec.height, "fps": self.spec.fps,
                "color_intrinsics": self.spec.color_intrinsics().to_dict(),
            },  # fmt: skip
            "T_base_camera": self.extrinsics.T_base_camera.tolist(),
            "frames": [
                {
                    "frame_number": f.frame_number,
                    "t_s": f.t_s,
                    "dropped": f.dropped,
                    "people": [
                        {
                            "torso_centre_base_m": p.torso_centre_base_m.tolist(),
                            "torso_centre_camera_m": p.torso_centre_camera_m.tolist(),
                        }
                        for p in f.people
                    ],
                }
                for f in self.frames
            ],
        }


# --------------------------------------------------------------------------- rendering


@dataclass(frozen=True)
class SceneOptions:
    wall_z_m: float = 4.0
    depth_noise_rel: float = 0.004  # std of depth noise / depth (D435i: <2% at 2 m)
    invalid_fraction: float = 0.02  # random pixels without depth
    invalid_left_band_px: int = 8  # the D435's invalid band at the left of the depth image
    cart_gap_m: float = 0.3  # the cart in front of a person is this much closer to the camera
    # A cart hiding the photograph's lower part. Off by default: MediaPipe then "sees" hips on
    # the cart and fits a smaller full body, moving the shoulders up by 4-7 cm (measured);
    # with the body running off the image's lower edge it does not.
    cart: bool = False
    cart_top_photo_row: float = 440.0  # photo row (of 512) where the cart's top edge is


class SceneRenderer:
    """Renders colour (colour camera) and depth (depth camera) images of a :class:`FrameSpec`."""

    def __init__(
        self,
        spec: SyntheticCameraSpec,
        T_base_camera: np.ndarray,
        options: SceneOptions | None = None,
        seed: int = 0,
    ) -> None:
        self.spec = spec
        self.T = np.asarray(T_base_camera, dtype=float)
        self.opt = options or SceneOptions()
        self.rng = np.random.default_rng(seed)
        self.ci = spec.color_intrinsics()
        self.di = spec.depth_intrinsics()
        self._wall = self._make_wall(seed)

    # ------------------------------------------------------------------ geometry

    def place(self, person: Person) -> PersonTruth:
        C_b = np.asarray(person.torso_centre_base_m, dtype=float)
        R, t = self.T[:3, :3], self.T[:3, 3]
        up_cam = R.T @ np.array([0.0, 0.0, 1.0])
        C_c = R.T @ (C_b - t)
        S_c = C_c + TORSO_HALF_LENGTH_M * up_cam
        surf = S_c - SURFACE_OFFSET_M * S_c / np.linalg.norm(S_c)
        z = float(surf[2])
        if z <= 0.2:
            raise ValueError(f"person at {C_b.tolist()} is behind or too close to the camera")
        mpp = _photo_metres_per_px()
        (ax, ay), (bx, by) = ASTRONAUT_SHOULDERS_PX
        if person.mirrored:
            ax, bx = 511.0 - ax, 511.0 - bx
        a0, b0 = (ax + bx) / 2.0, (ay + by) / 2.0
        kx, ky = self.ci.fx * mpp / z, self.ci.fy * mpp / z
        u0 = self.ci.fx * surf[0] / z + self.ci.ppx
        v0 = self.ci.fy * surf[1] / z + self.ci.ppy
        sh = np.array([[u0 + kx * (ax - a0), v0 + ky * (ay - b0)],
                       [u0 + kx * (bx - a0), v0 + ky * (by - b0)]])  # fmt: skip
        bottom = v0 + ky * (511.0 - b0)
        return PersonTruth(C_b, C_c, S_c, sh, z, float(bottom))

    def _photo_affine(self, person: Person, truth: PersonTruth) -> np.ndarray:
        mpp = _photo_metres_per_px()
        z = truth.depth_m
        kx, ky = self.ci.fx * mpp / z, self.ci.fy * mpp / z
        (ax, ay), (bx, by) = ASTRONAUT_SHOULDERS_PX
        if person.mirrored:
            ax, bx = 511.0 - ax, 511.0 - bx
        a0, b0 = (ax + bx) / 2.0, (ay + by) / 2.0
        u0, v0 = truth.shoulders_px.mean(axis=0)
        return np.array([[kx, 0.0, u0 - kx * a0], [0.0, ky, v0 - ky * b0]])

    def _color_to_depth_affine(self, z: float) -> np.ndarray:
        """Maps depth-image pixels to colour-image pixels for a fronto-parallel plane at z."""
        ci, di, b = self.ci, self.di, self.spec.baseline_m
        sx, sy = ci.fx / di.fx, ci.fy / di.fy
        return np.array(
            [[sx, 0.0, ci.ppx - sx * di.ppx + ci.fx * b / z], [0.0, sy, ci.ppy - sy * di.ppy]]
        )

    # ------------------------------------------------------------------ images

    def _make_wall(self, seed: int) -> np.ndarray:
        H, W = self.spec.height, self.spec.width
        rng = np.random.default_rng(seed + 1000)
        base = np.array([196.0, 192.0, 180.0])
        low = cv2.resize(rng.normal(0, 1, (6, 8)).astype(np.float32), (W, H), cv2.INTER_CUBIC)
        grain = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 1.5)
        img = base[None, None, :] + 14.0 * low[..., None] + 5.0 * grain[..., None]
        # a shelf and a poster so the wall is not uniform
        img[int(0.30 * H):int(0.34 * H), int(0.05 * W):int(0.40 * W)] = (120, 90, 60)
        img[int(0.12 * H):int(0.28 * H), int(0.70 * W):int(0.85 * W)] = (70, 110, 150)
        return np.clip(img, 0, 255).astype(np.uint8)

    def render(self, fs: FrameSpec) -> tuple[np.ndarray, np.ndarray, list[PersonTruth]]:
        """(colour RGB uint8 in the colour camera, depth uint16 in the depth camera, truths)."""
        H, W = self.spec.height, self.spec.width
        photo, pmask = _astronaut()
        color = self._wall.astype(np.float32)
        # layers for the depth image: (z, mask in colour pixels), drawn far to near
        layers: list[tuple[float, np.ndarray]] = [(self.opt.wall_z_m, np.ones((H, W), np.float32))]
        truths = [self.place(p) for p in fs.people]
        order = sorted(range(len(fs.people)), key=lambda i: -truths[i].depth_m)
        hole_layers: list[tuple[float, np.ndarray]] = []
        for i in order:
            person, tr = fs.people[i], truths[i]
            img, m = (photo[:, ::-1], pmask[:, ::-1]) if person.mirrored else (photo, pmask)
            A = self._photo_affine(person, tr)
            k = A[0, 0]
            interp = cv2.INTER_AREA if k < 1.0 else cv2.INTER_LINEAR
            small = cv2.resize(np.ascontiguousarray(img), None, fx=k, fy=A[1, 1],
                               interpolation=interp)  # fmt: skip
            small_m = cv2.resize(np.ascontiguousarray(m), None, fx=k, fy=A[1, 1],
                                 interpolation=interp)  # fmt: skip
            # translate the resized photo into place (sub-pixel)
            sx = small.shape[1] / img.shape[1]
            sy = small.shape[0] / img.shape[0]
            M = np.array([[k / sx, 0.0, A[0, 2]], [0.0, A[1, 1] / sy, A[1, 2]]])
            warped = cv2.warpAffine(small, M, (W, H), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT).astype(np.float32)  # fmt: skip
            alpha = cv2.warpAffine(small_m, M, (W, H), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT)  # fmt: skip
            color = color * (1.0 - alpha[..., None]) + warped * alpha[..., None]
            layers.append((tr.depth_m, (alpha > 0.5).astype(np.float32)))
            if fs.no_depth_on_people:
                hole_layers.append((tr.depth_m, (alpha > 0.02).astype(np.float32)))
            elif fs.holes_at_shoulders:
                hm = np.zeros((H, W), np.float32)
                r = max(3, int(round(0.07 * self.ci.fx / tr.depth_m)))
                for u, v in tr.shoulders_px:
                    cv2.circle(hm, (int(round(u)), int(round(v))), r, 1.0, -1)
                hole_layers.append((tr.depth_m, hm))
            # the cart that hides the photograph's lower edge
            top = A[1, 1] * self.opt.cart_top_photo_row + A[1, 2]
            if self.opt.cart and top < H:
                left = A[0, 2] - 0.05 * k * img.shape[1]
                right = A[0, 2] + 1.05 * k * img.shape[1]
                cart = np.zeros((H, W), np.float32)
                r0, c0, c1 = max(0, int(top)), max(0, int(left)), min(W, int(right) + 1)
                cart[r0:, c0:c1] = 1.0
                shade = np.linspace(95, 60, H - r0, dtype=np.float32)[:, None]
                color[r0:, c0:c1] = np.stack([shade * 1.1, shade * 0.95, shade * 0.8], -1)
                color[r0:r0 + max(2, (H - r0) // 20), c0:c1] = (150, 140, 125)
                layers.append((max(0.3, tr.depth_m - self.opt.cart_gap_m), cart))
        depth_m = self._render_depth(layers, hole_layers)
        units = np.round(depth_m / self.spec.depth_units_m)
        depth = np.clip(units, 0, 65535).astype(np.uint16)
        return np.clip(color, 0, 255).astype(np.uint8), depth, truths

    def _render_depth(
        self, layers: list[tuple[float, np.ndarray]], holes: list[tuple[float, np.ndarray]]
    ) -> np.ndarray:
        Hd, Wd = self.di.height, self.di.width
        depth = np.zeros((Hd, Wd), np.float32)
        flags = cv2.WARP_INVERSE_MAP | cv2.INTER_NEAREST
        for z, mask_c in layers:
            A = self._color_to_depth_affine(z)
            md = cv2.warpAffine(mask_c, A, (Wd, Hd), flags=flags, borderMode=cv2.BORDER_REPLICATE)
            depth = np.where(md > 0.5, np.float32(z), depth)
        for z, mask_c in holes:
            A = self._color_to_depth_affine(z)
            md = cv2.warpAffine(mask_c, A, (Wd, Hd), flags=flags, borderMode=cv2.BORDER_CONSTANT)
            depth[md > 0.5] = 0.0
        noise = self.rng.normal(0.0, self.opt.depth_noise_rel, depth.shape).astype(np.float32)
        depth = depth * (1.0 + noise)
        depth[self.rng.random(depth.shape) < self.opt.invalid_fraction] = 0.0
        depth[:, : self.opt.invalid_left_band_px] = 0.0
        # a dark window in the wall reads as no depth
        depth[int(0.05 * Hd):int(0.15 * Hd), int(0.45 * Wd):int(0.60 * Wd)] = np.where(
            depth[int(0.05 * Hd):int(0.15 * Hd), int(0.45 * Wd):int(0.60 * Wd)]
            >= self.opt.wall_z_m * 0.95, 0.0,
            depth[int(0.05 * Hd):int(0.15 * Hd), int(0.45 * Wd):int(0.60 * Wd)],
        )  # fmt: skip
        return depth


# --------------------------------------------------------------------------- recording

#: Background-only frames written before the described ones (numbers 0 .. LEAD_IN_FRAMES-1):
#: pyrealsense2 2.59 playback loses up to ~3 framesets at the start of a file (measured: 15
#: playbacks of one file started at frame 0, 1, 2 or 3) and may pair a colour frame with the
#: next depth frame there.
LEAD_IN_FRAMES = 6


class SyntheticRecordingWriter:
    """Writes colour + depth frames through ``rs.software_device`` and ``rs.recorder``.

    Use as a context manager; the ``.db3`` file is complete when the writer is closed."""

    def __init__(self, path: str | os.PathLike[str], spec: SyntheticCameraSpec,
                 compress: bool = True) -> None:
        self.path = Path(path)
        self.spec = spec
        self.compress = compress  # False: raw images, as fast to play as a live camera
        self._objs: dict[str, Any] = {}
        self.frames_written = 0

    def __enter__(self) -> SyntheticRecordingWriter:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        import pyrealsense2 as rs

        if self.path.suffix != ".db3":
            raise ValueError(f"{self.path}: pyrealsense2 records .db3 files only")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            self.path.unlink()
        s = self.spec
        dev = rs.software_device()
        dev.register_info(rs.camera_info.name, "Intel RealSense D435I (hrc-cell synthetic)")
        dev.register_info(rs.camera_info.serial_number, s.serial)
        dev.register_info(rs.camera_info.product_line, "D400")
        ds = dev.add_sensor("Stereo Module")
        cs = dev.add_sensor("RGB Camera")

        def rs_intr(ci: CameraIntrinsics) -> Any:
            i = rs.intrinsics()
            i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = (
                ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)  # fmt: skip
            i.model = rs.distortion.brown_conrady
            i.coeffs = [0.0] * 5
            return i

        vd = rs.video_stream()
        vd.type, vd.index, vd.uid = rs.stream.depth, 0, 0
        vd.width, vd.height, vd.fps, vd.bpp, vd.fmt = s.width, s.height, s.fps, 2, rs.format.z16
        vd.intrinsics = rs_intr(s.depth_intrinsics())
        vc = rs.video_stream()
        vc.type, vc.index, vc.uid = rs.stream.color, 0, 1
        vc.width, vc.height, vc.fps, vc.bpp, vc.fmt = s.width, s.height, s.fps, 3, rs.format.rgb8
        vc.intrinsics = rs_intr(s.color_intrinsics())
        dprof = ds.add_video_stream(vd)
        cprof = cs.add_video_stream(vc)
        ds.add_read_only_option(rs.option.depth_units, s.depth_units_m)
        ext = rs.extrinsics()
        ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        ext.translation = [s.baseline_m, 0.0, 0.0]
        dprof.register_extrinsics_to(cprof, ext)
        dev.create_matcher(rs.matchers.default)
        rec = rs.recorder(str(self.path), dev, bool(self.compress))
        sync = rs.syncer()
        ds.open(dprof)
        cs.open(cprof)
        ds.start(sync)
        cs.start(sync)
        self._objs = dict(rs=rs, dev=dev, ds=ds, cs=cs, dprof=dprof, cprof=cprof, rec=rec,
                          sync=sync)  # fmt: skip

    def write(self, color: np.ndarray, depth: np.ndarray, frame_number: int, t_s: float) -> None:
        """One colour (H, W, 3 RGB uint8) + depth (H, W uint16, depth camera) pair."""
        o = self._objs
        if not o:
            raise RuntimeError(f"{self.path}: writer not open")
        rs, s = o["rs"], self.spec
        if color.shape != (s.height, s.width, 3) or color.dtype != np.uint8:
            raise ValueError(f"colour frame must be ({s.height}, {s.width}, 3) uint8")
        if depth.shape != (s.height, s.width) or depth.dtype != np.uint16:
            raise ValueError(f"depth frame must be ({s.height}, {s.width}) uint16")
        color = np.ascontiguousarray(color)
        depth = np.ascontiguousarray(depth)
        t_ms = float(t_s) * 1000.0
        fd = rs.software_video_frame()
        fd.pixels, fd.stride, fd.bpp = depth, s.width * 2, 2
        fd.timestamp, fd.frame_number = t_ms, frame_number
        fd.domain = rs.timestamp_domain.hardware_clock
        fd.profile = o["dprof"].as_video_stream_profile()
        fd.depth_units = s.depth_units_m
        o["ds"].on_video_frame(fd)
        fc = rs.software_video_frame()
        fc.pixels, fc.stride, fc.bpp = color, s.width * 3, 3
        fc.timestamp, fc.frame_number = t_ms, frame_number
        fc.domain = rs.timestamp_domain.hardware_clock
        fc.profile = o["cprof"].as_video_stream_profile()
        o["cs"].on_video_frame(fc)
        o["sync"].try_wait_for_frames(1000)
        self.frames_written += 1

    def close(self) -> None:
        o = self._objs
        if not o:
            return
        for k in ("ds", "cs"):
            o[k].stop()
            o[k].close()
        self._objs = {}
        del o
        gc.collect()  # the recorder finishes the file when it is destroyed


def write_recording(
    path: str | os.PathLike[str],
    frames: list[FrameSpec],
    spec: SyntheticCameraSpec | None = None,
    T_base_camera: np.ndarray | None = None,
    options: SceneOptions | None = None,
    seed: int = 0,
    write_truth: bool = True,
    lead_in_frames: int = LEAD_IN_FRAMES,
    pace: bool = False,
    compress: bool = True,
    retime: bool = False,
    lead_in: FrameSpec | None = None,
) -> RecordingTruth:
    """Render ``frames`` and record them to ``path`` (.db3). Returns the ground truth.

    The recorder stamps messages with the wall-clock time they are written, and real-time
    playback follows those stamps; ``pace=True`` writes one frame per 1/fps of wall time, so
    real-time playback runs at the frame rate (otherwise it runs as fast as frames were
    rendered). Frame-by-frame playback is the same either way. ``retime=True`` gets the
    same result without the wait: the messages' stamps are rewritten afterwards to the
    frames' own times (:func:`retime_recording`). ``compress=False`` stores raw images (3x
    the size), so that playback costs no decoding, like a live camera. ``lead_in``: what the
    throw-away first frames show (default: the empty scene; a looping recording shows its
    first frame there, so that the restart is seamless)."""
    spec = spec or SyntheticCameraSpec()
    T = DEFAULT_T_BASE_CAMERA if T_base_camera is None else np.asarray(T_base_camera, float)
    renderer = SceneRenderer(spec, T, options, seed)
    ext = CameraExtrinsics(
        T_base_camera=T, intrinsics=spec.color_intrinsics(), serial=spec.serial,
        method="synthetic (exact)", n_samples=0,
    )  # fmt: skip
    truth = RecordingTruth(str(path), spec, ext)
    dt = 1.0 / spec.fps
    t0 = time.monotonic()

    def wait(n: int) -> None:
        if pace:
            delay = t0 + n * dt - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    with SyntheticRecordingWriter(path, spec, compress=compress) as w:
        color0, depth0, _ = renderer.render(lead_in or FrameSpec())
        for n in range(lead_in_frames):  # throw-away frames (playback may lose the first ones)
            wait(n)
            w.write(color0, depth0, n, n * dt)
        for i, fs in enumerate(frames):
            n = i + lead_in_frames
            color, depth, people = renderer.render(fs)
            truth.frames.append(FrameTruth(n, n * dt, people, dropped=fs.drop))
            wait(n)
            if not fs.drop:
                w.write(color, depth, n, n * dt)
    if retime:
        retime_recording(path, spec.fps)
    if write_truth:
        truth_path = Path(str(path) + ".truth.json")
        truth_path.write_text(json.dumps(truth.to_dict(), indent=1))
    return truth


def retime_recording(path: str | os.PathLike[str], fps: float) -> None:
    """Stamp every message of a ``.db3`` written by :class:`SyntheticRecordingWriter` with its
    frame's time (frame k at k / fps), so that real-time playback runs at ``fps`` however
    fast the frames were written. rosbag2 keeps one row per message in ``messages`` with the
    nanosecond ``timestamp`` real-time playback follows; the frame messages of each stream
    (image, metadata, camera info) come once per frame, in order, so the k-th message of such
    a topic belongs to frame k."""
    import sqlite3

    dt_ns = int(round(1e9 / fps))
    con = sqlite3.connect(str(path))
    try:
        topics = {tid: name for tid, name in con.execute("SELECT id, name FROM topics")}
        frame_topics = {tid for tid, name in topics.items() if "/image/" in name}
        rows = con.execute("SELECT id, topic_id, timestamp FROM messages ORDER BY id").fetchall()
        if not rows:
            return
        first = min(ts for _, tid, ts in rows if tid in frame_topics)
        seen: dict[int, int] = {}
        updates = []
        for mid, tid, _ in rows:
            if tid not in frame_topics:
                continue
            k = seen.get(tid, 0)
            seen[tid] = k + 1
            colour = "Color" in topics[tid]
            updates.append((first + k * dt_ns + (1000 if colour else 0), mid))
        con.executemany("UPDATE messages SET timestamp = ? WHERE id = ?", updates)
        con.commit()
    finally:
        con.close()


def straight_walk(
    start_base_m: Any, end_base_m: Any, n_frames: int, **frame_kw: Any
) -> list[FrameSpec]:
    """A person walking at constant speed from ``start`` to ``end`` over ``n_frames``."""
    a, b = np.asarray(start_base_m, float), np.asarray(end_base_m, float)
    out = []
    for i in range(n_frames):
        f = i / max(1, n_frames - 1)
        p = a + f * (b - a)
        out.append(FrameSpec(people=(Person(tuple(p)),), **frame_kw))
    return out


def eased_walk(
    start_base_m: Any,
    end_base_m: Any,
    n_frames: int,
    still_frames: int = 0,
    **frame_kw: Any,
) -> list[FrameSpec]:
    """A person standing for ``still_frames`` at ``start``, then walking to ``end`` over
    ``n_frames`` with a smooth start and stop (cosine easing: peak speed = pi/2 x mean)."""
    a, b = np.asarray(start_base_m, float), np.asarray(end_base_m, float)
    out = [FrameSpec(people=(Person(tuple(a)),), **frame_kw) for _ in range(still_frames)]
    for i in range(n_frames):
        f = (1.0 - np.cos(np.pi * i / max(1, n_frames - 1))) / 2.0
        out.append(FrameSpec(people=(Person(tuple(a + f * (b - a))),), **frame_kw))
    return out


@dataclass
class OperatorRound:
    """An operator going round a list of stops (work areas): the frames, and per frame the
    true torso centre (also while out of the camera's view) and the stop being worked at
    (None while walking)."""

    frames: list[FrameSpec]
    positions_m: np.ndarray  # (n, 3) robot base frame
    stop: list[int | None]


def operator_round(
    stops_m: list[Any],
    dwell_s: float = 3.0,
    walk_speed_mps: float = 0.8,
    fps: int = 30,
    out_of_view: tuple[int, ...] = (),
) -> OperatorRound:
    """Stand ``dwell_s`` at each stop in turn, walking between them (cosine easing, mean speed
    ``walk_speed_mps``), and back to the first: the last frame leads into the first, so the
    recording can loop. At the stops listed in ``out_of_view`` (and on the way to and from
    them, for the second nearer the stop) the operator is not in the picture."""
    frames: list[FrameSpec] = []
    pos: list[np.ndarray] = []
    stop: list[int | None] = []
    n_dwell = max(1, int(round(dwell_s * fps)))
    pts = [np.asarray(p, float) for p in stops_m]
    for i, a in enumerate(pts):
        b = pts[(i + 1) % len(pts)]
        hidden = i in out_of_view
        for _ in range(n_dwell):
            frames.append(FrameSpec() if hidden else FrameSpec(people=(Person(tuple(a)),)))
            pos.append(a)
            stop.append(i)
        n_walk = max(2, int(round(float(np.linalg.norm(b - a)) / walk_speed_mps * fps)))
        for k in range(n_walk):
            f = (1.0 - np.cos(np.pi * (k + 1) / n_walk)) / 2.0
            p = a + f * (b - a)
            near_hidden = ((hidden and k < fps) or
                           ((i + 1) % len(pts) in out_of_view and k >= n_walk - fps))
            frames.append(FrameSpec() if near_hidden else FrameSpec(people=(Person(tuple(p)),)))
            pos.append(p)
            stop.append(None)
    return OperatorRound(frames, np.array(pos), stop)


# --------------------------------------------------------------------------- command line

SCENES = ("walk", "two-people", "empty", "holes")


def scene_frames(scene: str, n_frames: int, fps: int = 30) -> list[FrameSpec]:
    """Frame lists for the command line (all in view of :data:`DEFAULT_T_BASE_CAMERA`)."""
    if scene == "walk":
        # at most ~1.2 m/s peak (a brisk walk): short clips walk part of the way
        still = min(8, n_frames // 4)
        a, b = np.array([-0.1, 0.65, 0.25]), np.array([0.3, -0.6, 0.28])
        reach = 1.2 * ((n_frames - still) / fps) / (np.pi / 2)
        b = a + (b - a) * min(1.0, reach / float(np.linalg.norm(b - a)))
        return eased_walk(a, b, n_frames - still, still)
    if scene == "two-people":
        a = Person((0.1, 0.45, 0.25))
        b = Person((0.0, -0.5, 0.25), mirrored=True)
        k = n_frames // 3
        return [FrameSpec(people=(a,))] * k + [FrameSpec(people=(a, b))] * k + [
            FrameSpec(people=(b,))
        ] * (n_frames - 2 * k)
    if scene == "empty":
        return [FrameSpec()] * n_frames
    if scene == "holes":
        a = Person((0.1, 0.3, 0.25))
        return [FrameSpec(people=(a,), holes_at_shoulders=True)] * n_frames
    raise ValueError(f"unknown scene {scene!r} (known: {', '.join(SCENES)})")


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m sim_backends.synthetic_camera",
        description="Write a synthetic RealSense recording (.db3) of the astronaut photograph "
        "with its ground truth (<out>.truth.json) and camera-to-robot transform file.",
    )
    p.add_argument("out", help="output .db3 file")
    p.add_argument("--scene", choices=SCENES, default="walk")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--extrinsics-out", help="also write the camera-to-robot transform file here")
    p.add_argument("--real-time", action="store_true",
                   help="write at the frame rate, so that real-time playback runs at it too")
    args = p.parse_args(argv)
    spec = SyntheticCameraSpec(width=args.width, height=args.height, fps=args.fps)
    frames = scene_frames(args.scene, args.frames, args.fps)
    truth = write_recording(args.out, frames, spec, seed=args.seed, pace=args.real_time)
    if args.extrinsics_out:
        truth.extrinsics.save(args.extrinsics_out)
    print(json.dumps({"recording": args.out, "truth": args.out + ".truth.json",
                      "extrinsics": args.extrinsics_out, "frames": len(truth.frames),
                      "first_frame_number": truth.frames[0].frame_number}))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
