"""Taking calibration samples with a robot and a camera.

``Acquisition`` drives any :class:`drivers.base.Robot` (the UR5e through ur_rtde, the UR
emulator, a simulator) and any frame source (:mod:`calibration.camera`) and writes every sample
into a :class:`calibration.session.Session` as it is taken.

- Automatic mode (``run_auto``): checks the robot is ready (connected, no protective or
  emergency stop, program running) and that its TCP is inside the safe box, prints the plan and
  asks for confirmation before the first motion, then for each generated pose: ``move_l``,
  wait for the motion to finish (with a timeout; a failed or stopped motion skips the pose),
  wait for the arm to settle, capture. A protective or emergency stop ends the run; Ctrl-C stops
  the robot. Poses are never sent to a robot whose TCP is outside the box.
- Manual mode (``run_manual``): the operator free-drives the arm (teach pendant) and presses a
  button (UR digital input, keyboard, web: any :class:`drivers.base.ButtonSource`) to take a
  sample; another button finishes.

A sample is kept only if the robot did not move while the image was taken (two readings
around the capture agree), so the pose and the image belong together.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from calibration.camera import FrameSource
from calibration.detect import BoardDetector
from calibration.geometry import pose_to_T, rotation_angle_deg
from calibration.poses import SafeBox
from calibration.session import Session
from drivers.base import ButtonSource, Clock, MotionState, Robot, RobotState


class AcquisitionError(RuntimeError):
    """The run cannot start or had to stop (robot not ready, safety stop, ...)."""


@dataclass
class MotionSettings:
    speed_mps: float = 0.1
    accel_mps2: float = 0.3
    settle_s: float = 0.5
    timeout_factor: float = 3.0  # x the nominal move time, plus min_timeout_s
    min_timeout_s: float = 5.0
    still_tol_mm: float = 0.5  # robot must not move more than this while capturing
    still_tol_deg: float = 0.1
    stale_s: float = 1.0  # a robot reading older than this is not used
    poll_s: float = 0.02


@dataclass
class AcquisitionSummary:
    taken: list[int] = field(default_factory=list)
    skipped: dict[int, str] = field(default_factory=dict)
    detected: int = 0
    aborted: str = ""


def _moved(a: RobotState, b: RobotState) -> tuple[float, float]:
    Ta, Tb = pose_to_T(a.tcp_pose), pose_to_T(b.tcp_pose)
    return (float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])) * 1000.0,
            rotation_angle_deg(Ta[:3, :3].T @ Tb[:3, :3]))


class Acquisition:
    def __init__(self, robot: Robot, camera: FrameSource, clock: Clock, session: Session,
                 box: SafeBox, motion: MotionSettings | None = None,
                 detector: BoardDetector | None = None,
                 say: Callable[[str], None] = print) -> None:
        self.robot = robot
        self.camera = camera
        self.clock = clock
        self.session = session
        self.box = box
        self.motion = motion or MotionSettings()
        self.detector = detector
        self.say = say
        self._last_detected = False

    # ---------------------------------------------------------------- checks

    def _state(self) -> RobotState:
        st = self.robot.read_latest()
        now = self.clock.now_s()
        if not st.connected:
            raise AcquisitionError(f"{self.robot.name}: not connected")
        if st.emergency_stop:
            raise AcquisitionError(f"{self.robot.name}: emergency stop is active")
        if st.protective_stop:
            raise AcquisitionError(f"{self.robot.name}: protective stop is active; clear it "
                                   "on the teach pendant")
        if now - st.t_s > self.motion.stale_s:
            raise AcquisitionError(f"{self.robot.name}: robot state is {now - st.t_s:.1f} s "
                                   "old (connection lost?)")
        return st

    def check_ready(self, need_program: bool = True) -> RobotState:
        if not self.robot.is_connected:
            raise AcquisitionError(f"{self.robot.name}: not connected")
        st = self._state()
        if need_program and not st.program_running:
            raise AcquisitionError(f"{self.robot.name}: the control program is not running "
                                   "(robot in local mode or stopped?)")
        return st

    # ---------------------------------------------------------------- sampling

    def take_sample(self, role: str, say_prefix: str = "") -> tuple[int, bool]:
        """Capture one image at the current pose and record both: (sample id, True), or
        (id, False) when the robot moved during the capture (recorded as a skip)."""
        self._last_detected = False
        sid = self.session.new_id()
        before = self._state()
        image = self.camera.capture()
        after = self._state()
        d_mm, d_deg = _moved(before, after)
        if d_mm > self.motion.still_tol_mm or d_deg > self.motion.still_tol_deg:
            why = (f"robot moved during the capture ({d_mm:.2f} mm, {d_deg:.3f} deg); hold "
                   "still when taking a sample")
            self.session.skip(sid, why)
            self.say(f"{say_prefix}sample {sid} not taken: {why}")
            return sid, False
        self.session.add_image(sid, image, after.t_s)
        self.session.add_pose(sid, before.tcp_pose, role, before.t_s, before.q_rad)
        msg = f"{say_prefix}sample {sid} ({role})"
        if self.detector is not None:
            det = self.detector.detect(image)
            self.session.append({"type": "detection", "id": sid, "ok": det.ok,
                                 "reason": det.reason, "n_corners": det.n_corners,
                                 "reproj_px": None if not det.ok else det.reproj_rms_px})
            msg += f": {det.summary()}"
            self._last_detected = det.ok
        self.say(msg)
        return sid, True

    def _wait_motion(self, target: Sequence[float], start: RobotState) -> str:
        """'' when the motion finished, else why it did not."""
        m = self.motion
        dist = float(np.linalg.norm(np.asarray(target[:3]) - start.tcp_pose[:3]))
        timeout = m.timeout_factor * (dist / m.speed_mps + m.speed_mps / m.accel_mps2) \
            + m.min_timeout_s
        t_end = self.clock.now_s() + timeout
        while True:
            st = self.robot.motion_status()
            if st.state is MotionState.DONE:
                return ""
            if st.state in (MotionState.FAILED, MotionState.STOPPED):
                return f"motion {st.state.value}" + (f": {st.message}" if st.message else "")
            state = self.robot.read_latest()
            if state.protective_stop or state.emergency_stop:
                raise AcquisitionError(
                    f"{self.robot.name}: {'emergency' if state.emergency_stop else 'protective'}"
                    " stop during the calibration motion; run stopped (the session is kept)")
            if self.clock.now_s() > t_end:
                self.robot.stop()
                return f"motion did not finish within {timeout:.0f} s"
            self.clock.sleep_until(self.clock.now_s() + m.poll_s)

    # ---------------------------------------------------------------- modes

    def plan_text(self, targets: Sequence[tuple[np.ndarray, str]], start: RobotState) -> str:
        m = self.motion
        lines = [
            f"The robot will move its TCP through {len(targets)} poses inside the safe box "
            f"({self.box.describe()}) with move_l at {m.speed_mps:.3f} m/s, "
            f"{m.accel_mps2:.2f} m/s^2.",
            f"Current TCP: {np.round(start.tcp_pose[:3], 3).tolist()} m; first target: "
            f"{np.round(targets[0][0][:3], 3).tolist()} m.",
            "Keep the cell clear; the emergency stop must be within reach.",
        ]
        return "\n".join(lines)

    def run_auto(self, targets: Sequence[tuple[np.ndarray, str]],
                 confirm: Callable[[str], bool]) -> AcquisitionSummary:
        """Visit ``targets`` ((pose, role) pairs, UR-style poses) and sample at each."""
        out = AcquisitionSummary()
        if not targets:
            raise AcquisitionError("no poses to visit")
        start = self.check_ready()
        if not self.box.contains(start.tcp_pose):
            raise AcquisitionError(
                f"the TCP {np.round(start.tcp_pose[:3], 3).tolist()} m is outside the safe box "
                f"({self.box.describe()}): jog the robot into the box first (the first move is "
                "a straight line from where it is)")
        for pose, _role in targets:
            if not self.box.contains(pose):
                raise AcquisitionError(f"planned pose {np.round(pose[:3], 3).tolist()} is "
                                       "outside the safe box (refusing to move)")
        if not confirm(self.plan_text(targets, start)):
            out.aborted = "not confirmed by the operator; the robot did not move"
            self.session.note(out.aborted)
            return out
        m = self.motion
        n = len(targets)
        try:
            for k, (pose, role) in enumerate(targets, start=1):
                prefix = f"[{k:>2}/{n}] "
                st = self._state()
                self.robot.move_l([float(v) for v in pose], m.speed_mps, m.accel_mps2)
                why = self._wait_motion(pose, st)
                if why:
                    sid = self.session.new_id()
                    self.session.skip(sid, f"pose {np.round(pose, 4).tolist()}: {why}")
                    out.skipped[sid] = why
                    self.say(f"{prefix}pose skipped: {why}")
                    continue
                self.clock.sleep_until(self.clock.now_s() + m.settle_s)
                reached = self.robot.read_latest()
                d_mm = float(np.linalg.norm(reached.tcp_pose[:3] - np.asarray(pose[:3]))) * 1e3
                if d_mm > 5.0:
                    self.say(f"{prefix}note: TCP is {d_mm:.1f} mm from the target (the sample "
                             "uses the pose the robot reports)")
                sid, ok = self.take_sample(role, prefix)
                if ok:
                    out.taken.append(sid)
                    out.detected += int(self._last_detected)
                else:
                    out.skipped[sid] = "robot moved during the capture"
        except KeyboardInterrupt:
            self.robot.stop()
            self.session.note("interrupted by the operator (Ctrl-C); robot stopped")
            raise
        except AcquisitionError as e:
            self.robot.stop()
            self.session.note(f"stopped: {e}")
            raise
        return out

    def run_manual(self, buttons: ButtonSource, sample_button: str, finish_button: str,
                   max_samples: int = 1000, holdout_every: int = 0,
                   timeout_s: float | None = None) -> AcquisitionSummary:
        """Take a sample at each press of ``sample_button`` until ``finish_button`` (or
        ``max_samples``). Every ``holdout_every``-th sample is held out for ``verify``."""
        out = AcquisitionSummary()
        self.check_ready(need_program=False)
        self.say(f"manual mode: free-drive the robot so the board is in view, hold still, "
                 f"press {sample_button!r} to take a sample, {finish_button!r} to finish")
        t_end = None if timeout_s is None else self.clock.now_s() + timeout_s
        n = 0
        while len(out.taken) < max_samples:
            for ev in buttons.poll():
                if ev.button == finish_button:
                    return out
                if ev.button != sample_button:
                    continue
                n += 1
                role = "holdout" if holdout_every and n % holdout_every == 0 else "calib"
                sid, ok = self.take_sample(role, f"[{n:>2}] ")
                if ok:
                    out.taken.append(sid)
                    out.detected += int(self._last_detected)
            if t_end is not None and self.clock.now_s() > t_end:
                out.aborted = "manual mode timed out"
                return out
            self.clock.sleep_until(self.clock.now_s() + 0.05)
        return out
