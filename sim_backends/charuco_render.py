"""Synthetic ChArUco images for calibration tests: the board as a virtual camera sees it.

``BoardRenderer`` draws a ChArUco board (OpenCV's own board image as the texture) into the
image of a pinhole camera (optionally with lens distortion) for a known board pose. Every
output pixel is traced back to the board plane (inverse mapping with ``cv2.remap``), rendered
``supersample`` times finer and averaged down, so edges are anti-aliased like a real sensor's.
Then come the degradations a test wants to control:

- ``corner_noise_px``: each chessboard vertex is drawn displaced by a Gaussian offset (per
  axis, in pixels): the image itself carries the corner error, so the detector, not a shortcut,
  has to find it (a smooth bilinear displacement field between vertices);
- ``blur_sigma_px``: Gaussian blur (focus, motion);
- ``pixel_noise``: Gaussian sensor noise in grey levels, and a random gain per image.

``SyntheticCamera`` is a frame source (``serial``, ``intrinsics``, ``capture()``) that reads
the pose of a :class:`drivers.base.Robot` when it captures, adds the robot's pose error (the
flange is not exactly where the controller says), and renders the board where it truly is, for
an eye-to-hand scene (camera fixed, board on the flange) or an eye-in-hand one. The scene holds
the ground truth; ``truth_log`` keeps what each capture really saw. All randomness comes from
one seeded generator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.board import BoardSpec
from calibration.camera import distort_pixels, project, undistort_pixels
from calibration.geometry import (
    T_to_pose,
    inv,
    look_rotation,
    make_T,
    matrix_to_rotvec,
    perturb,
    pose_to_T,
    rotation_angle_deg,
    rotvec_to_matrix,
)
from drivers.base import Clock, FlagConnection, MotionState, MotionStatus, Robot, RobotState
from drivers.perception.extrinsics import CameraIntrinsics


@dataclass
class RenderNoise:
    corner_noise_px: float = 0.0  # per-axis std of the drawn chessboard vertices
    blur_sigma_px: float = 0.0
    pixel_noise: float = 0.0  # std in grey levels (0..255)
    gain_range: tuple[float, float] = (1.0, 1.0)  # image brightness factor, uniform


class BoardRenderer:
    """Renders one board into images of one camera."""

    def __init__(self, board: BoardSpec, intrinsics: CameraIntrinsics, supersample: int = 2,
                 margin_m: float | None = None, black: float = 25.0, white: float = 225.0,
                 background: float = 110.0) -> None:
        self.board = board
        self.intrinsics = intrinsics
        self.supersample = max(1, int(supersample))
        self.margin_m = board.square_length_m * 0.5 if margin_m is None else float(margin_m)
        self.black, self.white, self.background = float(black), float(white), float(background)
        self._K = intrinsics.camera_matrix()
        self._textures: dict[int, tuple[np.ndarray, float, float]] = {}

    def _texture(self, px_per_m: float) -> tuple[np.ndarray, float, float]:
        """(texture, texels per metre, margin in metres as drawn). One texture per octave of
        resolution (cached), at least 2 texels per output sample, a whole number of texels
        per square so the drawn corners sit exactly on the board geometry."""
        L = self.board.square_length_m
        level = max(4, int(math.ceil(math.log2(max(px_per_m * L, 1.0) * 2.0))))
        # OpenCV's remap takes images below 32767 pixels a side
        level = min(level, int(math.log2(30000 / (max(self.board.squares_x,
                                                       self.board.squares_y) + 2))))
        if level not in self._textures:
            n = 2 ** level  # texels per square
            ppm = n / L
            img = self.board.cv_board().generateImage(
                (n * self.board.squares_x, n * self.board.squares_y), marginSize=0,
                borderBits=1)
            m_px = int(round(self.margin_m * ppm))
            if m_px > 0:
                img = cv2.copyMakeBorder(img, m_px, m_px, m_px, m_px, cv2.BORDER_CONSTANT,
                                         value=255)
            f = img.astype(np.float32) / 255.0
            tex = self.black + f * (self.white - self.black)
            self._textures[level] = (tex.astype(np.float32), ppm, m_px / ppm)
        return self._textures[level]

    def corner_pixels(self, T_cam_board: np.ndarray) -> np.ndarray:
        """Ideal-pixel positions of the ChArUco corners (no distortion, no noise)."""
        return project(self.intrinsics, T_cam_board, self.board.corner_points())

    def render(self, T_cam_board: np.ndarray, rng: np.random.Generator,
               noise: RenderNoise | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(8-bit grey image, (N, 2) drawn corner positions in ideal pixels)."""
        noise = noise or RenderNoise()
        intr = self.intrinsics
        W, H, s = intr.width, intr.height, self.supersample
        b = self.board
        sx, sy, L = b.squares_x, b.squares_y, b.square_length_m
        # per-vertex image offsets (pixels) of the (sx+1) x (sy+1) chessboard grid
        if noise.corner_noise_px > 0:
            offsets = rng.normal(0.0, noise.corner_noise_px, (sy + 1, sx + 1, 2))
        else:
            offsets = np.zeros((sy + 1, sx + 1, 2))
        gain = float(rng.uniform(*noise.gain_range))

        out = np.full((H * s, W * s), self.background, dtype=np.float32)
        # board outline (with margin) in ideal pixels -> bounding box of the work
        m = self.margin_m
        outline = np.array([[-m, -m, 0], [sx * L + m, -m, 0], [sx * L + m, sy * L + m, 0],
                            [-m, sy * L + m, 0]])
        pc = outline @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
        drawn = self._drawn_corners(T_cam_board, offsets)
        if np.all(pc[:, 2] > 1e-3):
            uv = self._K @ (pc.T / pc[:, 2])
            uvd = distort_pixels(intr, uv[:2].T)
            pad = 3 + 3 * noise.corner_noise_px
            x0 = int(max(0, math.floor(np.nanmin(uvd[:, 0]) - pad)))
            x1 = int(min(W, math.ceil(np.nanmax(uvd[:, 0]) + pad)))
            y0 = int(max(0, math.floor(np.nanmin(uvd[:, 1]) - pad)))
            y1 = int(min(H, math.ceil(np.nanmax(uvd[:, 1]) + pad)))
            if x1 > x0 and y1 > y0:
                self._draw(out, T_cam_board, offsets, (x0, x1, y0, y1))
        img = cv2.resize(out, (W, H), interpolation=cv2.INTER_AREA) if s > 1 else out
        img = img * gain
        if noise.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), noise.blur_sigma_px)
        if noise.pixel_noise > 0:
            img = img + rng.normal(0.0, noise.pixel_noise, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8), drawn

    def _drawn_corners(self, T_cam_board: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        b = self.board
        ideal = self.corner_pixels(T_cam_board)
        # ChArUco corner id k is inner vertex (col = k % (sx-1) + 1, row = k // (sx-1) + 1)
        k = np.arange(b.n_corners)
        cols = k % (b.squares_x - 1) + 1
        rows = k // (b.squares_x - 1) + 1
        return ideal + offsets[rows, cols]

    def _draw(self, out: np.ndarray, T_cam_board: np.ndarray, offsets: np.ndarray,
              box: tuple[int, int, int, int]) -> None:
        intr, s = self.intrinsics, self.supersample
        x0, x1, y0, y1 = box
        b = self.board
        L = b.square_length_m
        # sample centres of the supersampled grid, in image pixel coordinates
        us = (np.arange(x0 * s, x1 * s, dtype=np.float64) + 0.5) / s - 0.5
        vs = (np.arange(y0 * s, y1 * s, dtype=np.float64) + 0.5) / s - 0.5
        uu, vv = np.meshgrid(us, vs)
        shape = uu.shape
        if _check_model_is_none(intr):
            iu, iv = uu.ravel(), vv.ravel()
        else:
            ideal = undistort_pixels(intr, np.stack([uu.ravel(), vv.ravel()], axis=-1))
            iu, iv = ideal[:, 0], ideal[:, 1]
        Hm = self._K @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1],
                                        T_cam_board[:3, 3]])
        Hi = np.linalg.inv(Hm)

        def to_board(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            w = Hi[2, 0] * u + Hi[2, 1] * v + Hi[2, 2]
            return ((Hi[0, 0] * u + Hi[0, 1] * v + Hi[0, 2]) / w,
                    (Hi[1, 0] * u + Hi[1, 1] * v + Hi[1, 2]) / w, w)

        X, Y, w = to_board(iu, iv)
        if np.any(offsets):
            # one fixed-point step of H(p) + d(p) = x (d is sub-pixel and smooth); the
            # vertex offsets are interpolated bilinearly by remap on the vertex grid
            gx = (X / L).astype(np.float32).reshape(shape)
            gy = (Y / L).astype(np.float32).reshape(shape)
            dx = cv2.remap(offsets[..., 0].astype(np.float32), gx, gy, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE).ravel()
            dy = cv2.remap(offsets[..., 1].astype(np.float32), gx, gy, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE).ravel()
            X, Y, w = to_board(iu - dx, iv - dy)
        # points seen from behind the board plane or behind the camera have w <= 0
        tex, ppm, m = self._texture(s * intr.fx / max(T_cam_board[2, 3], 0.05))
        mapx = ((X + m) * ppm - 0.5).astype(np.float32)
        mapy = ((Y + m) * ppm - 0.5).astype(np.float32)
        th, tw = tex.shape
        valid = (w > 0) & (mapx >= -0.5) & (mapy >= -0.5) & (mapx <= tw - 0.5) & (
            mapy <= th - 0.5)
        vals = cv2.remap(tex, mapx.reshape(shape), mapy.reshape(shape), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        region = out[y0 * s:y1 * s, x0 * s:x1 * s]
        valid = valid.reshape(shape)
        region[valid] = vals[valid]


def _check_model_is_none(intr: CameraIntrinsics) -> bool:
    return all(c == 0.0 for c in intr.coeffs)


# --------------------------------------------------------------------------- scenes


@dataclass
class CalibrationScene:
    """Ground truth of a synthetic calibration set-up.

    eye-to-hand: ``T_base_camera`` fixed, board on the flange at ``T_flange_board``.
    eye-in-hand: camera on the flange at ``T_flange_camera``, board fixed at ``T_base_board``.
    """

    setup: str
    board: BoardSpec
    intrinsics: CameraIntrinsics
    T_base_camera: np.ndarray | None = None
    T_flange_board: np.ndarray | None = None
    T_flange_camera: np.ndarray | None = None
    T_base_board: np.ndarray | None = None
    # where poses are generated (TCP positions), and the rough point the tool z axis aims at
    safe_box_min_m: tuple[float, float, float] = (0.30, -0.25, 0.25)
    safe_box_max_m: tuple[float, float, float] = (0.60, 0.25, 0.55)
    aim_at_m: tuple[float, float, float] = (1.3, 0.3, 0.8)
    serial: str = "synthetic-0001"

    def T_cam_board(self, T_base_flange: np.ndarray) -> np.ndarray:
        """Board pose in the camera frame when the flange is truly at ``T_base_flange``."""
        if self.setup == "eye-to-hand":
            return inv(self.T_base_camera) @ T_base_flange @ self.T_flange_board
        return inv(T_base_flange @ self.T_flange_camera) @ self.T_base_board

    @property
    def truth(self) -> np.ndarray:
        """The transform the calibration has to find (the result file's T_base_camera)."""
        return self.T_base_camera if self.setup == "eye-to-hand" else self.T_flange_camera


def default_intrinsics(width: int = 1280, height: int = 720) -> CameraIntrinsics:
    """Intrinsics like a RealSense D435 colour stream (about 69 degrees horizontal FOV)."""
    f = 0.71 * width
    return CameraIntrinsics(width, height, f, f, width / 2.0 - 0.5 + 3.2,
                            height / 2.0 - 0.5 - 1.7, "brown_conrady", (0.0, 0.0, 0.0, 0.0, 0.0))


def eye_to_hand_scene(board: BoardSpec | None = None,
                      intrinsics: CameraIntrinsics | None = None) -> CalibrationScene:
    """A camera on a post 1.3 m in front of and 0.8 m above the robot base, looking at the
    workspace; a board on the flange about 2 cm in front of the flange face."""
    board = board or BoardSpec(7, 5, 0.045, 0.034, "DICT_4X4_50")
    intrinsics = intrinsics or default_intrinsics()
    cam_pos = np.array([1.30, 0.30, 0.80])
    target = np.array([0.45, 0.0, 0.40])
    R_cam = look_rotation(target - cam_pos, [0.0, 0.0, -1.0])  # z forward, image x ~ down?
    # make image "down" point to base -z: camera y axis ~ -z_base
    z = R_cam[:, 2]
    y = np.array([0.0, 0.0, -1.0]) - np.dot([0.0, 0.0, -1.0], z) * z
    y /= np.linalg.norm(y)
    R_cam = np.column_stack([np.cross(y, z), y, z])
    T_base_camera = make_T(R_cam, cam_pos)
    # board: printed face along tool +z, its frame's z into the board = tool -z; centred on
    # the tool axis, 2 cm out, with a small mounting rotation about the tool axis
    c = board.center_m
    R_fb = np.diag([1.0, -1.0, -1.0])
    small = cv2.Rodrigues(np.radians([1.5, -2.0, 7.0]).reshape(3, 1))[0]
    R_fb = small @ R_fb
    T_flange_board = make_T(R_fb, np.array([0.004, -0.003, 0.02]) - R_fb @ c)
    return CalibrationScene("eye-to-hand", board, intrinsics, T_base_camera=T_base_camera,
                            T_flange_board=T_flange_board,
                            aim_at_m=(1.25, 0.35, 0.75))


def eye_in_hand_scene(board: BoardSpec | None = None,
                      intrinsics: CameraIntrinsics | None = None) -> CalibrationScene:
    """A camera on the flange looking along the tool z axis, a board flat on the table."""
    board = board or BoardSpec(7, 5, 0.045, 0.034, "DICT_4X4_50")
    intrinsics = intrinsics or default_intrinsics()
    small = cv2.Rodrigues(np.radians([0.8, -1.2, 91.0]).reshape(3, 1))[0]
    T_flange_camera = make_T(small, [0.035, -0.06, 0.045])
    # board on the table, printed face up: board z (into the board) = base -z
    c = board.center_m
    R_bb = np.diag([1.0, -1.0, -1.0])
    T_base_board = make_T(R_bb, np.array([0.50, 0.05, 0.0]) - R_bb @ c)
    return CalibrationScene("eye-in-hand", board, intrinsics, T_flange_camera=T_flange_camera,
                            T_base_board=T_base_board, safe_box_min_m=(0.38, -0.10, 0.45),
                            safe_box_max_m=(0.62, 0.20, 0.65), aim_at_m=(0.50, 0.05, 0.0))


# --------------------------------------------------------------------------- camera


@dataclass
class CaptureTruth:
    T_base_flange_reported: np.ndarray
    T_base_flange_true: np.ndarray
    T_cam_board: np.ndarray
    drawn_corners_px: np.ndarray


@dataclass
class SyntheticCamera:
    """A frame source that renders the scene's board for the robot's current (true) pose.

    ``robot_pose_noise_mm`` / ``robot_pose_noise_deg``: per-axis std of the difference between
    the pose the robot reports and where its flange is.
    """

    scene: CalibrationScene
    robot: Robot
    seed: int = 0
    noise: RenderNoise = field(default_factory=RenderNoise)
    robot_pose_noise_mm: float = 0.0
    robot_pose_noise_deg: float = 0.0
    supersample: int = 2
    truth_log: list[CaptureTruth] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._renderer = BoardRenderer(self.scene.board, self.scene.intrinsics,
                                       supersample=self.supersample)
        self.serial = self.scene.serial
        self.intrinsics = self.scene.intrinsics

    def capture(self) -> np.ndarray:
        reported = pose_to_T(self.robot.read_latest().tcp_pose)
        true = perturb(reported, self._rng, self.robot_pose_noise_mm / 1000.0,
                       self.robot_pose_noise_deg)
        T_cb = self.scene.T_cam_board(true)
        img, drawn = self._renderer.render(T_cb, self._rng, self.noise)
        self.truth_log.append(CaptureTruth(reported, true, T_cb, drawn))
        return img


def render_views(scene: CalibrationScene, flange_poses: Sequence[np.ndarray], seed: int = 0,
                 noise: RenderNoise | None = None, supersample: int = 2
                 ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Render the board for each true flange pose (4x4): a list of (image, T_cam_board)."""
    rng = np.random.default_rng(seed)
    r = BoardRenderer(scene.board, scene.intrinsics, supersample=supersample)
    out = []
    for T in flange_poses:
        T_cb = scene.T_cam_board(T)
        img, _ = r.render(T_cb, rng, noise)
        out.append((img, T_cb))
    return out


# --------------------------------------------------------------------------- a 6-DoF arm


class ArmClock(Clock):
    """Virtual time of a :class:`SimArm`: ``sleep_until`` advances the arm."""

    def __init__(self, arm: SimArm) -> None:
        self._arm = arm

    def now_s(self) -> float:
        return self._arm.t_s

    def sleep_until(self, t_s: float) -> None:
        while self._arm.t_s + 1e-9 < t_s:
            self._arm.step()


class SimArm(FlagConnection, Robot):
    """A 6-DoF Cartesian arm in virtual time for calibration scenes.

    The simulated cell's robot (and the UR emulator built on it) keeps a fixed tool
    orientation, which a hand-eye calibration cannot use (pure translations are degenerate).
    This arm moves position and orientation together along a straight line and a slerp at
    ``speed_mps`` (and at most ``max_rot_radps``), refuses targets beyond ``reach_m`` from the
    base like a controller whose inverse kinematics fails, and reports its pose as
    ``tcp_pose``. ``clock`` is its virtual clock.
    """

    name = "sim_arm"

    def __init__(self, start_pose: Sequence[float], dt_s: float = 0.01, reach_m: float = 0.85,
                 max_rot_radps: float = 1.0) -> None:
        self.T = pose_to_T(start_pose)
        self.dt_s = float(dt_s)
        self.reach_m = float(reach_m)
        self.max_rot_radps = float(max_rot_radps)
        self.t_s = 0.0
        self.clock = ArmClock(self)
        self.protective_stop = False
        self.emergency_stop = False
        self._connected = False
        self._state = MotionState.IDLE
        self._from = self.T.copy()
        self._to: np.ndarray | None = None
        self._dur = 0.0
        self._elapsed = 0.0
        self._message = ""

    def read_latest(self) -> RobotState:
        pose = T_to_pose(self.T)
        return RobotState(t_s=self.t_s, q_rad=np.full(6, np.nan), tcp_pose=pose,
                          x_r_m=pose[:3].copy(), speed_scaling=1.0,
                          protective_stop=self.protective_stop,
                          emergency_stop=self.emergency_stop, controller_time_s=self.t_s,
                          connected=self._connected)

    def move_l(self, pose: Sequence[float], speed_mps: float, accel_mps2: float) -> None:
        if self.protective_stop or self.emergency_stop:
            self._state, self._message = MotionState.FAILED, "robot is stopped"
            return
        if len(pose) == 3:
            target = self.T.copy()
            target[:3, 3] = pose
        else:
            target = pose_to_T(pose)
        if np.linalg.norm(target[:3, 3]) > self.reach_m:
            self._state = MotionState.FAILED
            self._message = f"target out of reach ({np.linalg.norm(target[:3, 3]):.2f} m)"
            return
        dist = float(np.linalg.norm(target[:3, 3] - self.T[:3, 3]))
        ang = math.radians(rotation_angle_deg(self.T[:3, :3].T @ target[:3, :3]))
        self._from, self._to = self.T.copy(), target
        self._dur = max(dist / max(speed_mps, 1e-6), ang / self.max_rot_radps)
        self._elapsed = 0.0
        self._message = ""
        self._state = MotionState.MOVING if self._dur > 0 else MotionState.DONE
        if self._state is MotionState.DONE:
            self.T = target.copy()

    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        raise NotImplementedError("SimArm is Cartesian: use move_l")

    def motion_status(self) -> MotionStatus:
        prog = 1.0 if self._dur <= 0 else min(1.0, self._elapsed / self._dur)
        tgt = None if self._to is None else tuple(self.read_latest().tcp_pose)
        return MotionStatus(self._state, prog, tgt, self._message)

    def stop(self) -> None:
        if self._state is MotionState.MOVING:
            self._state = MotionState.STOPPED

    def step(self) -> None:
        self.t_s += self.dt_s
        if self._state is not MotionState.MOVING or self.protective_stop or self.emergency_stop:
            return
        self._elapsed += self.dt_s
        f = min(1.0, self._elapsed / self._dur)
        R0, R1 = self._from[:3, :3], self._to[:3, :3]
        R = R0 @ rotvec_to_matrix(matrix_to_rotvec(R0.T @ R1) * f)
        self.T = make_T(R, self._from[:3, 3] + f * (self._to[:3, 3] - self._from[:3, 3]))
        if f >= 1.0:
            self.T = self._to.copy()
            self._state = MotionState.DONE
