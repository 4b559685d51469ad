"""The simulated cell in virtual time: robot, operator and safety function.

``SimCell`` owns the world and the virtual clock; its ``robot``, ``tracker`` and ``buttons``
implement the driver interfaces of :mod:`drivers.base`, so the cell controller drives it exactly
as it drives hardware. ``clock.sleep_until(t)`` advances the world tick by tick instead of
sleeping, so a run goes as fast as the CPU allows (see ``bench/sim.py`` for the factor).

The robot TCP moves along straight segments at ``speed * s`` where s is the safety function of
the current robot and human positions, evaluated every tick, as a UR controller applies its
speed scaling. ``move_j`` interpolates the joints instead (the leading joint at ``speed * s``)
and the TCP follows the forward kinematics; for UR models the reported joint angles are real
(``drivers.ur.kinematics``: the analytic IK of the TCP pose, seeded with the previous answer).
``fork()`` copies the whole world, random state included, so that the oracle can try each
candidate action against the true future.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import numpy as np

from drivers.base import (
    ButtonEvent,
    ButtonSource,
    Clock,
    DeviceError,
    FlagConnection,
    HumanEstimate,
    HumanTracker,
    MotionState,
    MotionStatus,
    Robot,
    RobotState,
    TrackStatus,
)
from drivers.ur.kinematics import (
    SeededIK,
    kinematics_for_model,
    matrix_to_rotvec,
    rotvec_to_matrix,
)
from sim_backends.human import SimHuman
from sim_backends.safety import make_safety


class VirtualClock(Clock):
    def __init__(self, cell: SimCell) -> None:
        self._cell = cell

    def now_s(self) -> float:
        return self._cell.t_s

    def sleep_until(self, t_s: float) -> None:
        cell = self._cell
        while cell.t_s + 1e-9 < t_s:
            cell.step()


class SimRobot(FlagConnection, Robot):
    """Cartesian robot: the TCP follows straight segments at the commanded speed times s.

    ``move_l`` changes the orientation too when the target's differs (interpolated with the
    same path fraction as the position). ``move_j`` moves in joint space: every joint reaches
    its target together, the one with the largest travel at the commanded speed times s."""

    name = "sim_robot"

    def __init__(self, cell: SimCell, start_m: Sequence[float], orientation: Sequence[float]):
        self._cell = cell
        self.pos = np.array(start_m, dtype=float)
        self.orientation = np.array(orientation, dtype=float)
        self._connected = False
        self._target: np.ndarray | None = None
        self._start = self.pos.copy()
        self._length = 0.0
        self._done_len = 0.0
        self._speed = 0.0
        self._state = MotionState.IDLE
        self._message = ""
        self._rot: tuple[np.ndarray, np.ndarray] | None = None  # move_l: (R0, rotvec R0->R1)
        self._joint: tuple[np.ndarray, np.ndarray] | None = None  # move_j: (q0, q1)
        self.q: np.ndarray | None = None  # exact joint state when known (after a joint move)
        self.s = 1.0
        self.protective_stop = False
        self.emergency_stop = False
        self.program_running = True
        self.speed_slider = 1.0
        # fault injection (SimCell.drop_connection / stall_robot)
        self.frozen: RobotState | None = None  # the last reading, repeated while the link is down
        self.refuse_connect_until_s = -math.inf
        self.stalled = False

    # Device
    def connect(self) -> None:
        if self._cell.t_s < self.refuse_connect_until_s:
            raise DeviceError(f"{self.name}: link down until t={self.refuse_connect_until_s:.1f} "
                              "s (fault injection)")
        self._connected = True
        self.frozen = None

    # Robot
    def read_latest(self) -> RobotState:
        if self.frozen is not None:
            return self.frozen
        pose = np.concatenate([self.pos, self.orientation])
        s = 0.0 if (self.protective_stop or self.emergency_stop) else self.s
        q = self.q.copy() if self.q is not None else self._cell.joint_positions(pose)
        return RobotState(
            t_s=self._cell.t_s, q_rad=q, tcp_pose=pose,
            x_r_m=self.pos.copy(), speed_scaling=s, speed_slider=self.speed_slider,
            speed_scaling_combined=s * self.speed_slider,
            protective_stop=self.protective_stop, emergency_stop=self.emergency_stop,
            program_running=self.program_running, controller_time_s=self._cell.t_s,
            connected=self._connected,
        )

    def move_l(self, pose: Sequence[float], speed_mps: float, accel_mps2: float) -> None:
        if self.protective_stop or self.emergency_stop or not self.program_running:
            self._state = MotionState.FAILED
            return
        self._leave_joint_state()
        target = np.array(pose[:3], dtype=float)
        self._start = self.pos.copy()
        self._target = target
        self._joint = None
        self._rot = None
        if len(pose) >= 6:
            r0 = rotvec_to_matrix(self.orientation)
            r1 = rotvec_to_matrix(pose[3:6])
            if not np.allclose(r0, r1, rtol=0.0, atol=1e-12):
                self._rot = (r0, matrix_to_rotvec(r0.T @ r1))
        self._length = float(np.linalg.norm(target - self._start))
        self._done_len = 0.0
        self._speed = float(speed_mps)
        if self._length <= 1e-9 and self._rot is not None:
            # a pure re-orientation: paced as if the TCP were 0.1 m from the rotation axis
            self._length = float(np.linalg.norm(self._rot[1])) * 0.1
            self._target = self.pos.copy()
        self._state = MotionState.MOVING if self._length > 1e-9 else MotionState.DONE
        if self._state is MotionState.DONE:
            self.pos = target

    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        kin = self._cell.kinematics
        if kin is None:
            raise NotImplementedError(
                f"robot model {self._cell.cfg.robot.model!r} has no kinematic model; "
                "move_j needs a UR model (UR3e, UR5e, UR10e, UR16e)")
        q1 = np.array(q_rad, dtype=float)
        if q1.shape != (6,) or not np.all(np.isfinite(q1)):
            raise ValueError(f"move_j needs 6 finite joint angles, got {q_rad!r}")
        if self.protective_stop or self.emergency_stop or not self.program_running:
            self._state = MotionState.FAILED
            return
        q0 = self.q if self.q is not None else self._cell.joint_positions(
            np.concatenate([self.pos, self.orientation]))
        if not np.all(np.isfinite(q0)):
            self._state = MotionState.FAILED
            self._message = "current joint angles unknown (pose out of reach)"
            return
        self._joint = (np.array(q0, dtype=float), q1)
        self._rot = None
        self.q = self._joint[0].copy()
        self._start = self.pos.copy()
        self._target = kin.fk_position(q1)
        self._length = float(np.max(np.abs(q1 - self._joint[0])))
        self._done_len = 0.0
        self._speed = float(speed_radps)
        self._state = MotionState.MOVING if self._length > 1e-12 else MotionState.DONE
        if self._state is MotionState.DONE:
            self._set_joints(q1)

    def _set_joints(self, q: np.ndarray) -> None:
        t = self._cell.kinematics.fk(q)
        self.q = np.array(q, dtype=float)
        self.pos = t[:3, 3].copy()
        self.orientation = matrix_to_rotvec(t[:3, :3])

    def _leave_joint_state(self) -> None:
        """Before a Cartesian move: continue the IK from the exact joint state."""
        if self.q is not None and self._cell.ik is not None and hasattr(self._cell.ik, "set_seed"):
            self._cell.ik.set_seed(self.q)
        self.q = None

    def motion_status(self) -> MotionStatus:
        prog = 1.0 if self._length <= 0 else min(1.0, self._done_len / self._length)
        if self._joint is not None:
            tgt = tuple(float(v) for v in self._joint[1])
        else:
            tgt = None if self._target is None else tuple(self._target)
        return MotionStatus(self._state, prog, tgt, self._message)

    def stop(self) -> None:
        if self._state is MotionState.MOVING:
            self._state = MotionState.STOPPED

    def step(self, dt_s: float, s: float) -> None:
        self.s = s
        if self._state is not MotionState.MOVING:
            return
        if self.protective_stop or self.emergency_stop or self.stalled:
            return
        self._done_len += self._speed * s * self.speed_slider * dt_s
        if self._joint is not None:
            q0, q1 = self._joint
            if self._done_len >= self._length:
                self._set_joints(q1)
                self._state = MotionState.DONE
            else:
                self._set_joints(q0 + (self._done_len / self._length) * (q1 - q0))
            return
        if self._done_len >= self._length:
            self.pos = self._target.copy()
            if self._rot is not None:
                self.orientation = matrix_to_rotvec(self._rot[0] @ rotvec_to_matrix(self._rot[1]))
            self._state = MotionState.DONE
        else:
            f = self._done_len / self._length
            self.pos = self._start + f * (self._target - self._start)
            if self._rot is not None:
                self.orientation = matrix_to_rotvec(
                    self._rot[0] @ rotvec_to_matrix(f * self._rot[1]))


class SimTracker(FlagConnection, HumanTracker):
    """The operator's true centroid, optionally with Gaussian measurement noise."""

    name = "sim_tracker"

    def __init__(self, cell: SimCell, noise_m: float = 0.0) -> None:
        self._cell = cell
        self.noise_m = noise_m
        self._connected = False

    def read_latest(self) -> HumanEstimate:
        c = self._cell
        if c.human.hidden:
            return HumanEstimate(c.t_s, TrackStatus.NO_PERSON, None, 0.0, c.tick)
        p = c.human.pos.copy()
        if self.noise_m > 0:
            p += c.sensor_rng.normal(0.0, self.noise_m, 3)
        return HumanEstimate(c.t_s, TrackStatus.OK, p, 1.0, c.tick)


class SimButtons(FlagConnection, ButtonSource):
    """The operator's button presses, emitted when the simulated human starts an operation."""

    name = "sim_buttons"

    def __init__(self, cell: SimCell) -> None:
        self._cell = cell
        self._connected = False
        self._queue: list[ButtonEvent] = []

    def push(self, ev: ButtonEvent) -> None:
        self._queue.append(ev)

    def poll(self) -> list[ButtonEvent]:
        out, self._queue = self._queue, []
        return out


class SimCell:
    """The whole simulated world. ``cfg`` is a :class:`runtime.config.CellConfig`."""

    def __init__(self, cfg, seed: int = 0, tracker_noise_m: float = 0.0,
                 joint_model: bool = True) -> None:
        self.cfg = cfg
        self.dt_s = cfg.dt_s
        self.t_s = 0.0
        self.tick = 0
        ss = np.random.SeedSequence(seed)
        h_seed, s_seed = ss.spawn(2)
        self.human_rng = np.random.default_rng(h_seed)
        self.sensor_rng = np.random.default_rng(s_seed)
        self.safety = make_safety(cfg.safety)
        self.human = SimHuman(cfg.human, self.human_rng)
        start = cfg.robot.pick_position_m[:2] + (
            cfg.robot.pick_position_m[2] + cfg.robot.approach_height_m,)
        self.robot = SimRobot(self, start, cfg.robot.tool_orientation_rad)
        self.tracker = SimTracker(self, tracker_noise_m)
        self.buttons = SimButtons(self)
        self.clock = VirtualClock(self)
        self._ramp = cfg.safety.ramp_up_s
        self.s = self.safety(self.robot.pos, self.human.pos)
        # UR models: real joint angles from the analytic IK (None for a "generic" robot)
        self.kinematics = kinematics_for_model(cfg.robot.model)
        self.ik = None if self.kinematics is None else SeededIK(self.kinematics)
        if not joint_model:  # fast evaluation loops need no joint angles (q_rad is nan)
            self.ik = None
        self.bounce: tuple[int, float] | None = None  # fault injection: the next press bounces

    def joint_positions(self, pose: np.ndarray) -> np.ndarray:
        if self.ik is None:
            return np.full(6, np.nan)
        return self.ik(pose)

    def step(self) -> None:
        """Advance the world by one tick: human, then s at the new positions, then the robot."""
        dt = self.dt_s
        self.tick += 1
        self.t_s = self.tick * dt
        self.human.step(self.t_s, dt)
        for ev in self.human.pop_events():
            self.buttons.push(ButtonEvent(ev.t_s, ev.button, "sim"))
            if self.bounce is not None:
                n, spacing = self.bounce
                self.bounce = None
                for k in range(1, n + 1):
                    self.buttons.push(ButtonEvent(ev.t_s + k * spacing, ev.button, "sim"))
        s = self.safety(self.robot.pos, self.human.pos, self.human.speed_mps)
        if self._ramp > 0 and s > self.s:
            s = min(s, self.s + dt / self._ramp)
        self.s = s
        self.robot.step(dt, s)

    def fork(self) -> SimCell:
        """A deep copy of the world (random states included): the same future, to try actions."""
        return copy.deepcopy(self)

    def true_distance_m(self) -> float:
        return self.safety.distance(self.robot.pos, self.human.pos)

    # ------------------------------------------------------------------ fault injection
    # For the controller's tests and bench/soak.py: each call makes the simulated cell behave
    # as the named fault would on the real one. None of them is used by a normal run.
    def inject_protective_stop(self) -> None:
        """UR protective stop: the robot halts, reports s = 0 and refuses new motions until
        :meth:`release_protective_stop` (the operator unlocking it on the teach pendant)."""
        self.robot.protective_stop = True

    def release_protective_stop(self) -> None:
        self.robot.protective_stop = False

    def inject_emergency_stop(self) -> None:
        """Emergency stop: as a protective stop, reported as ``emergency_stop``."""
        self.robot.emergency_stop = True

    def release_emergency_stop(self) -> None:
        self.robot.emergency_stop = False

    def drop_connection(self, down_s: float = 0.0) -> None:
        """The robot link is lost: readings freeze at the last one with ``connected=False``
        (as ur_rtde's getters return stale values), the current motion stops, and
        ``robot.connect()`` raises DeviceError for the next ``down_s`` seconds."""
        r = self.robot
        last = r.read_latest()
        r.frozen = RobotState(**{**last.__dict__, "connected": False})
        r.disconnect()
        r.stop()
        r.refuse_connect_until_s = self.t_s + down_s

    def hide_human(self, hidden: bool = True) -> None:
        """The tracker loses the person (reports NO_PERSON) until called with False."""
        self.human.hidden = hidden

    def inject_button_bounce(self, extra: int = 2, spacing_s: float = 0.004) -> None:
        """The operator's next press bounces: ``extra`` more presses of the same button follow
        it, ``spacing_s`` apart."""
        self.bounce = (int(extra), float(spacing_s))

    def stall_robot(self, stalled: bool = True) -> None:
        """The robot reports its speed scaling but does not move (a motion that never ends)."""
        self.robot.stalled = stalled

