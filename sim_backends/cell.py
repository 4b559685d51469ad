"""The simulated cell in virtual time: robot, operator and safety function.

``SimCell`` owns the world and the virtual clock; its ``robot``, ``tracker`` and ``buttons``
implement the driver interfaces of :mod:`drivers.base`, so the cell controller drives it exactly
as it drives hardware. ``clock.sleep_until(t)`` advances the world tick by tick instead of
sleeping, so a run goes as fast as the CPU allows (see ``bench/sim.py`` for the factor).

The robot TCP moves along straight segments at ``speed * s`` where s is the safety function of
the current robot and human positions, evaluated every tick, as a UR controller applies its
speed scaling. ``fork()`` copies the whole world, random state included, so that the oracle can
try each candidate action against the true future.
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
    HumanEstimate,
    HumanTracker,
    MotionState,
    MotionStatus,
    Robot,
    RobotState,
    TrackStatus,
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


class SimRobot(Robot):
    """Cartesian robot: the TCP follows straight segments at the commanded speed times s."""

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
        self.s = 1.0
        self.protective_stop = False
        self.emergency_stop = False
        self.program_running = True
        self.speed_slider = 1.0

    # Device
    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    # Robot
    def read_latest(self) -> RobotState:
        pose = np.concatenate([self.pos, self.orientation])
        s = 0.0 if (self.protective_stop or self.emergency_stop) else self.s
        return RobotState(
            t_s=self._cell.t_s, q_rad=self._cell.joint_positions(pose), tcp_pose=pose,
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
        target = np.array(pose[:3], dtype=float)
        self._start = self.pos.copy()
        self._target = target
        self._length = float(np.linalg.norm(target - self._start))
        self._done_len = 0.0
        self._speed = float(speed_mps)
        self._state = MotionState.MOVING if self._length > 1e-9 else MotionState.DONE
        if self._state is MotionState.DONE:
            self.pos = target

    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        raise NotImplementedError("the Cartesian simulator takes move_l only")

    def motion_status(self) -> MotionStatus:
        prog = 1.0 if self._length <= 0 else min(1.0, self._done_len / self._length)
        tgt = None if self._target is None else tuple(self._target)
        return MotionStatus(self._state, prog, tgt)

    def stop(self) -> None:
        if self._state is MotionState.MOVING:
            self._state = MotionState.STOPPED

    def step(self, dt_s: float, s: float) -> None:
        self.s = s
        if self._state is not MotionState.MOVING:
            return
        if self.protective_stop or self.emergency_stop:
            return
        self._done_len += self._speed * s * self.speed_slider * dt_s
        if self._done_len >= self._length:
            self.pos = self._target.copy()
            self._state = MotionState.DONE
        else:
            f = self._done_len / self._length
            self.pos = self._start + f * (self._target - self._start)


class SimTracker(HumanTracker):
    """The operator's true centroid, optionally with Gaussian measurement noise."""

    name = "sim_tracker"

    def __init__(self, cell: SimCell, noise_m: float = 0.0) -> None:
        self._cell = cell
        self.noise_m = noise_m
        self._connected = False

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def read_latest(self) -> HumanEstimate:
        c = self._cell
        if c.human.hidden:
            return HumanEstimate(c.t_s, TrackStatus.NO_PERSON, None, 0.0, c.tick)
        p = c.human.pos.copy()
        if self.noise_m > 0:
            p += c.sensor_rng.normal(0.0, self.noise_m, 3)
        return HumanEstimate(c.t_s, TrackStatus.OK, p, 1.0, c.tick)


class SimButtons(ButtonSource):
    """The operator's button presses, emitted when the simulated human starts an operation."""

    name = "sim_buttons"

    def __init__(self, cell: SimCell) -> None:
        self._cell = cell
        self._connected = False
        self._queue: list[ButtonEvent] = []

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def push(self, ev: ButtonEvent) -> None:
        self._queue.append(ev)

    def poll(self) -> list[ButtonEvent]:
        out, self._queue = self._queue, []
        return out


class SimCell:
    """The whole simulated world. ``cfg`` is a :class:`runtime.config.CellConfig`."""

    def __init__(self, cfg, seed: int = 0, tracker_noise_m: float = 0.0) -> None:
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
        self.ik = None  # optional callable pose -> q (set when a kinematic model is wired in)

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


def nominal_move_s(a: Sequence[float], b: Sequence[float], speed_mps: float) -> float:
    return math.dist(a, b) / speed_mps
