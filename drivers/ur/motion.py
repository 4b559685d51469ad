"""URRobot's motion (a mixin of :class:`drivers.ur.driver.URRobot`): moveL / moveJ issued
through the command worker, their completion and progress, stop, the explicit recovery after
a safety stop, and the speed slider (off by default, NOT a safety function)."""

from __future__ import annotations

import concurrent.futures
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.base import DeviceNotConnectedError, MotionState, MotionStatus, RobotState
from drivers.ur import wire
from drivers.ur.config import JOINT_ACCEL_MAX, JOINT_SPEED_MAX, TOOL_ACCEL_MAX, TOOL_SPEED_MAX
from drivers.ur.errors import (
    URCommandError,
    URConfigError,
    URConnectionError,
    URProgramNotRunningError,
    URProtectiveStopError,
)
from drivers.ur.parts import CommandQueue, _async_update
from drivers.ur.readings import ConnectionState


@dataclass
class _Motion:
    kind: str  # "l" (moveL), "j" (moveJ), "jik" (moveJ to a pose, controller's IK)
    target: tuple[float, ...]
    start: np.ndarray
    speed: float
    accel: float
    issued_t: float
    state: MotionState = MotionState.MOVING
    message: str = ""
    acked_t: float | None = None
    op_before: int | None = None
    op_seen_running: bool = False
    stop_requested: bool = False
    progress: float = 0.0
    roundtrip_s: float | None = None


class _MotionCommands:
    """Motion, recovery and the speed slider of :class:`drivers.ur.driver.URRobot` (mixin)."""

    # ------------------------------------------------------------------ motion
    def _fail_motion(self, message: str) -> None:
        with self._lock:
            m = self._motion
            if m is not None and m.state is MotionState.MOVING:
                m.state, m.message = MotionState.FAILED, message

    def _motion_blocker(self) -> str | None:
        if self._state is ConnectionState.DISCONNECTED:
            return "not connected"
        if self._state is ConnectionState.LOST:
            return f"connection lost ({self._control_reason})"
        if self._state is ConnectionState.STALE:
            return "readings are stale"
        b = self._control_blocker(self._latest)
        if b is not None:
            return b[1]
        if not self._control_ready or self._worker is None or self._worker.c is None:
            return f"control unavailable: {self._control_reason}"
        return None

    def _start_motion(self, kind: str, target: tuple[float, ...], speed: float, accel: float,
                      start: np.ndarray) -> None:
        now = time.monotonic()
        m = _Motion(kind, target, start, speed, accel, now)
        with self._lock:
            old = self._motion
            if old is not None and old.state is MotionState.MOVING:
                old.state, old.message = MotionState.STOPPED, "superseded by a new motion"
            self._motion = m
            blocker = self._motion_blocker()
            if blocker is not None:
                m.state, m.message = MotionState.FAILED, blocker
                return
        before = self._async.op_id if self._async is not None else None
        w = self._worker
        if w is None:
            with self._lock:
                m.state, m.message = MotionState.FAILED, "control unavailable"
            return

        def run(c, io):
            t0 = time.monotonic()
            if kind == "l":
                ok = c.moveL(list(target), speed, accel, True)
            elif kind == "j":
                ok = c.moveJ(list(target), speed, accel, True)
            else:
                ok = c.moveJ_IK(list(target), speed, accel, True)
            rt = time.monotonic() - t0
            stat = c.getAsyncOperationProgressEx()
            self._async = _async_update(self._async, int(stat.operationId()),
                                        bool(stat.isAsyncOperationRunning()))
            return ok, rt

        def done(fut: concurrent.futures.Future) -> None:
            with self._lock:
                if fut.cancelled():
                    if m.state is MotionState.MOVING:
                        m.state, m.message = MotionState.STOPPED, "cancelled before it was sent"
                    return
                exc = fut.exception()
                if exc is not None:
                    if m.state is MotionState.MOVING:
                        m.state, m.message = MotionState.FAILED, f"controller call failed: {exc}"
                    return
                ok, rt = fut.result()
                m.acked_t, m.op_before, m.roundtrip_s = time.monotonic(), before, rt
                self.stats["commands"] += 1
                self.stats["last_command_roundtrip_s"] = rt
                if not ok and m.state is MotionState.MOVING:
                    b = self._control_blocker(self._latest)
                    m.state = MotionState.FAILED
                    m.message = "controller refused the motion" + (f": {b[1]}" if b else "")

        fut = w.submit(f"move{kind.upper()}", run)
        fut.add_done_callback(done)

    @staticmethod
    def _check_args(values: Sequence[float], n: tuple[int, ...], what: str) -> list[float]:
        try:
            v = [float(x) for x in values]
        except (TypeError, ValueError):
            raise ValueError(f"{what}: expected numbers, got {values!r}") from None
        if len(v) not in n or not all(math.isfinite(x) for x in v):
            raise ValueError(f"{what}: expected {' or '.join(map(str, n))} finite numbers, got "
                             f"{values!r}")
        return v

    @staticmethod
    def _check_range(v: float, hi: float, what: str) -> float:
        v = float(v)
        if not (0.0 < v <= hi):
            raise ValueError(f"{what} must be in (0, {hi}], got {v}")
        return v

    def move_l(self, pose: Sequence[float], speed_mps: float, accel_mps2: float) -> None:
        """Start a linear move of the TCP (6 values, or 3 keeping the current orientation)."""
        p = self._check_args(pose, (3, 6), "move_l pose")
        v = self._check_range(speed_mps, TOOL_SPEED_MAX, "move_l speed_mps")
        a = self._check_range(accel_mps2, TOOL_ACCEL_MAX, "move_l accel_mps2")
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        if len(p) == 3:
            p = p + [float(x) for x in st.tcp_pose[3:6]]
        self._start_motion("l", tuple(p), v, a, st.tcp_pose[:3].copy())

    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        """Start a joint move to ``q_rad`` (6 joint angles)."""
        q = self._check_args(q_rad, (6,), "move_j q_rad")
        if any(abs(x) > 2 * math.pi for x in q):
            raise ValueError(f"move_j q_rad: joint angles must be within +/- 2 pi, got {q}")
        v = self._check_range(speed_radps, JOINT_SPEED_MAX, "move_j speed_radps")
        a = self._check_range(accel_radps2, JOINT_ACCEL_MAX, "move_j accel_radps2")
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        self._start_motion("j", tuple(q), v, a, st.q_rad.copy())

    def move_to(self, name: str, joint: bool = False, speed: float | None = None,
                accel: float | None = None) -> None:
        """Move to a named pose of ``config.named_poses``: linearly (moveL), or in joint space
        with the controller's own inverse kinematics (moveJ_IK) when ``joint``."""
        poses = self.cfg.named_poses
        if name not in poses:
            raise KeyError(f"UR controller {self.host}: no named pose {name!r}; known: "
                           f"{', '.join(sorted(poses)) or '(none configured)'}")
        pose = poses[name]
        if not joint:
            self.move_l(pose, speed or self.cfg.default_speed_mps,
                        accel or self.cfg.default_accel_mps2)
            return
        v = self._check_range(speed or self.cfg.default_joint_speed_radps, JOINT_SPEED_MAX,
                              "move_to speed")
        a = self._check_range(accel or self.cfg.default_joint_accel_radps2, JOINT_ACCEL_MAX,
                              "move_to accel")
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        self._start_motion("jik", tuple(pose), v, a, st.tcp_pose[:3].copy())

    def _at_target(self, m: _Motion, st: RobotState) -> tuple[bool, float]:
        """(reached, progress in [0, 1])."""
        if m.kind == "j":
            q1 = np.array(m.target)
            total = float(np.max(np.abs(q1 - m.start)))
            left = float(np.max(np.abs(q1 - st.q_rad)))
            prog = 1.0 if total < 1e-9 else 1.0 - left / total
            return left <= self.cfg.joint_tolerance_rad, min(1.0, max(0.0, prog))
        x1 = np.array(m.target[:3])
        d = x1 - m.start
        total = float(np.linalg.norm(d))
        left = float(np.linalg.norm(x1 - st.tcp_pose[:3]))
        if total < 1e-9:
            prog = 1.0
        else:
            prog = float(np.dot(st.tcp_pose[:3] - m.start, d)) / (total * total)
        return left <= self.cfg.position_tolerance_m, min(1.0, max(0.0, prog))

    def motion_status(self) -> MotionStatus:
        """State of the last commanded motion (never blocks)."""
        with self._lock:
            m = self._motion
            if m is None:
                return MotionStatus(MotionState.IDLE)
            st = self._latest
            if m.state is MotionState.MOVING and st is not None:
                self._update_motion(m, st)
            return MotionStatus(m.state, m.progress, m.target, m.message)

    def _update_motion(self, m: _Motion, st: RobotState) -> None:
        now = time.monotonic()
        reached, prog = self._at_target(m, st)
        m.progress = max(m.progress, prog)
        if self._state is ConnectionState.LOST:
            m.state, m.message = MotionState.FAILED, f"connection lost: {self._control_reason}"
            return
        b = self._control_blocker(st)
        if b is not None and st.t_s >= m.issued_t:
            m.state, m.message = MotionState.FAILED, b[1]
            return
        if m.acked_t is None:
            return
        a = self._async
        if a is None or a.t_s < m.acked_t:
            return
        started = a.op_id != m.op_before
        if a.running and started:
            m.op_seen_running = True
            return
        if a.running:
            return
        if not started and not m.op_seen_running:
            # the finished op is still the previous one: our op not started yet, unless it
            # already came and went between two polls (then the arm is at the target)
            if reached and now - m.acked_t > 0.05:
                m.state, m.progress = MotionState.DONE, 1.0
            return
        # our asynchronous operation has finished
        if reached:
            m.state, m.progress = MotionState.DONE, 1.0
            return
        if st.t_s < a.changed_t + 0.01 and now - a.changed_t < 0.1:
            return  # wait for a reading taken after the finish (the two streams race)
        if m.stop_requested:
            m.state, m.message = MotionState.STOPPED, "stopped"
        else:
            _, prog = self._at_target(m, st)
            m.state = MotionState.FAILED
            m.message = f"motion ended before the target (progress {prog:.2f})"

    def stop(self) -> None:
        """Decelerate and stop the current motion (stopL or stopJ)."""
        with self._lock:
            m = self._motion
            if m is None or m.state is not MotionState.MOVING:
                return
            m.stop_requested = True
            w = self._worker
            if m.acked_t is None and w is not None:
                # not sent yet: drop it from the queue
                with w.cond:
                    for item in list(w.queue):
                        if item[0].startswith("move"):
                            w.queue.remove(item)
                            item[2].cancel()
                if m.acked_t is None and w.busy_since is None:
                    m.state, m.message = MotionState.STOPPED, "stopped before it was sent"
                    return
        if w is None or w.c is None:
            return
        dec = self.cfg.stop_deceleration
        if m.kind == "l":
            w.submit("stopL", lambda c, io: c.stopL(dec, False), front=True)
        else:
            w.submit("stopJ", lambda c, io: c.stopJ(dec, False), front=True)

    # ------------------------------------------------------------------ recovery
    def unlock_protective_stop(self) -> None:
        """Unlock a protective stop through the dashboard. Only after its cause is removed; the
        controller refuses within 5 s of the stop (e-Series)."""
        try:
            with wire.Dashboard(self.host, timeout_s=self.cfg.connect_timeout_s) as db:
                answer = db.command("unlock protective stop")
        except wire.DashboardError as e:
            raise URConnectionError(self.host, str(e)) from None
        if "releasing" not in answer.lower():
            raise URProtectiveStopError(self.host, f"the controller did not unlock: {answer}")

    def recover(self, unlock_protective_stop: bool = False, timeout_s: float = 10.0) -> None:
        """Make motions possible again after a fault, explicitly (never automatic):
        unlock a protective stop if asked, then restart the control script (or rebuild the
        control interface) if it is not running. Raises the error that still blocks."""
        if self._state is ConnectionState.DISCONNECTED:
            raise DeviceNotConnectedError(f"UR controller {self.host}: call connect() first")
        deadline = time.monotonic() + timeout_s
        if self._state is not ConnectionState.CONNECTED:
            if not self._wait_state(ConnectionState.CONNECTED, deadline):
                raise URConnectionError(self.host, f"connection is {self._state.value}; "
                                                   "waited for the watchdog to reconnect")
        st = self.read_fresh()
        if st.emergency_stop:
            raise self._control_blocker(st)[0]
        if st.protective_stop:
            if not unlock_protective_stop:
                raise self._control_blocker(st)[0]
            self.unlock_protective_stop()
            if not self._wait(lambda s: not s.protective_stop, deadline - time.monotonic()):
                raise URProtectiveStopError(self.host, "still in protective stop after unlock")
        st = self.read_fresh()
        b = self._control_blocker(st, for_start=True)
        if b is not None:
            raise b[0]
        if self.cfg.read_only:
            return
        w = self._worker
        if w is None or w.c is None:
            err = self._open_control()
            if err is not None:
                raise err
        elif not st.program_running:
            fut = w.submit("reuploadScript", lambda c, io: c.reuploadScript(), front=True)
            try:
                ok = fut.result(max(0.1, deadline - time.monotonic()))
            except concurrent.futures.TimeoutError:
                raise URCommandError(self.host, "reuploadScript() did not return") from None
            if not ok:
                raise URProgramNotRunningError(self.host, "reuploading the control script "
                                                          "failed")
            if not self._wait(lambda s: s.program_running, max(0.1, deadline - time.monotonic())):
                raise URProgramNotRunningError(self.host, "the control script did not start "
                                                          "after reuploading it")
            # reuploadScript() returns once the script is sent, and the control interface reads
            # the controller over its own RTDE connection: until that one sees the script
            # playing too, ur_rtde refuses every motion (runtime_state STOPPED -> false).
            if not self._control_sees_program(w, deadline):
                raise URProgramNotRunningError(self.host, "the control interface does not see "
                                                          "the control script running")
        self._control_ready, self._control_reason = True, ""
        with self._lock:
            m = self._motion
            if m is not None and m.state is not MotionState.MOVING:
                self._motion = None

    def _control_sees_program(self, w: CommandQueue, deadline: float) -> bool:
        """Poll the control interface's own isProgramRunning() until true or ``deadline``."""
        while True:
            fut = w.submit("isProgramRunning", lambda c, io: bool(c.isProgramRunning()),
                           front=True)
            try:
                if fut.result(max(0.05, deadline - time.monotonic())):
                    return True
            except Exception:  # noqa: BLE001 - a timeout or a dead interface: not running
                return False
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def _wait_state(self, state: ConnectionState, deadline: float) -> bool:
        while time.monotonic() < deadline:
            if self._state is state:
                return True
            time.sleep(0.01)
        return False

    # ------------------------------------------------------------------ speed slider
    def set_speed_slider(self, fraction: float) -> None:
        """Write the pendant's speed slider (0..1). Requires ``enable_speed_slider``; NOT a
        safety function."""
        if not self.cfg.enable_speed_slider:
            raise URConfigError(self.cfg.source, "enable_speed_slider",
                                "speed slider writes are disabled (the slider is not a safety "
                                "function; enable it explicitly to use it)")
        f = float(fraction)
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"speed slider fraction must be in [0, 1], got {fraction!r}")
        w = self._worker
        if w is None or w.io is None:
            raise URConnectionError(self.host, "the IO interface is not connected")
        fut = w.submit("setSpeedSlider", lambda c, io: io.setSpeedSlider(f))
        fut.result(self.cfg.command_timeout_s)
