"""The robot's pick and place actions as sequences of motions through the Robot interface.

A task is a *pick* (above the pick point -> down -> grip -> up) followed by a *place* action
into a chosen box (above the box -> down -> release -> up -> back above the pick point). Each
step carries the robot goal g_r it belongs to, the learning feature: the box while the robot
heads to it and releases, the pick point on the way back and during the pick. (With the box as
goal on the way back too, the samples at "above the pick point, goal box a" would mix the start
of a place into a with the end of one, and the model could not tell a good box from a bad one.)
``Sequencer.tick`` never blocks: it reads the motion status and the clock and issues the next
motion when one is done. The robot controller applies its own speed scaling to every motion;
nothing here changes it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from drivers.base import MotionState, Robot


class StepKind(enum.Enum):
    MOVE = "move"
    WAIT = "wait"


@dataclass(frozen=True)
class Step:
    kind: StepKind
    label: str
    pose: tuple[float, ...] = ()  # MOVE: 6-value TCP pose
    duration_s: float = 0.0  # WAIT
    goal_m: tuple[float, ...] = ()  # g_r while this step runs (x, y, z)


class MotionFailed(RuntimeError):
    pass


class CellGeometry:
    """Named poses of the cell, built from the robot section of the config."""

    def __init__(self, robot_cfg) -> None:
        self.cfg = robot_cfg
        self.orient = tuple(robot_cfg.tool_orientation_rad)
        self.pick = np.array(robot_cfg.pick_position_m, dtype=float)
        self.boxes = np.array([b.position_m for b in robot_cfg.boxes], dtype=float)
        self.h = robot_cfg.approach_height_m

    def pose(self, xyz, above: bool = False) -> tuple[float, ...]:
        p = np.array(xyz, dtype=float)
        if above:
            p = p + np.array([0.0, 0.0, self.h])
        return tuple(float(v) for v in p) + self.orient

    def pick_steps(self) -> list[Step]:
        c = self.cfg
        g = tuple(float(v) for v in self.pick)
        steps = [Step(StepKind.MOVE, "pick:above", self.pose(self.pick, True), goal_m=g)]
        if c.pick_feed_s > 0:
            steps.append(Step(StepKind.WAIT, "pick:feed", duration_s=c.pick_feed_s, goal_m=g))
        steps += [
            Step(StepKind.MOVE, "pick:down", self.pose(self.pick), goal_m=g),
            Step(StepKind.WAIT, "pick:grip", duration_s=c.grip_dwell_s, goal_m=g),
            Step(StepKind.MOVE, "pick:up", self.pose(self.pick, True), goal_m=g),
        ]
        return steps

    def place_steps(self, box: int) -> list[Step]:
        b = self.boxes[box]
        g = tuple(float(v) for v in b)
        gp = tuple(float(v) for v in self.pick)
        return [
            Step(StepKind.MOVE, f"place{box}:above", self.pose(b, True), goal_m=g),
            Step(StepKind.MOVE, f"place{box}:down", self.pose(b), goal_m=g),
            Step(StepKind.WAIT, f"place{box}:release", duration_s=self.cfg.release_dwell_s,
                 goal_m=g),
            Step(StepKind.MOVE, f"place{box}:up", self.pose(b, True), goal_m=g),
            Step(StepKind.MOVE, f"place{box}:return", self.pose(self.pick, True), goal_m=gp),
        ]

    def home_pose(self) -> tuple[float, ...]:
        return self.pose(self.cfg.home_position_m)


class Sequencer:
    """Runs one list of steps on a robot, one tick at a time."""

    def __init__(self, robot: Robot, speed_mps: float, accel_mps2: float,
                 move_timeout_s: float = 600.0) -> None:
        self.robot = robot
        self.speed = speed_mps
        self.accel = accel_mps2
        self.move_timeout_s = move_timeout_s
        self.steps: list[Step] = []
        self.index = 0
        self._step_started_s = 0.0
        self._issued = False

    def start(self, steps: list[Step], now_s: float) -> None:
        self.steps = list(steps)
        self.index = 0
        self._issued = False
        self._step_started_s = now_s

    @property
    def done(self) -> bool:
        return self.index >= len(self.steps)

    @property
    def current(self) -> Step | None:
        return None if self.done else self.steps[self.index]

    @property
    def goal_m(self) -> tuple[float, ...] | None:
        """g_r of the running step (None when the list is done)."""
        return None if self.done else self.steps[self.index].goal_m

    def restart_current(self, now_s: float) -> None:
        """Re-issue the current step (after a pause or a protective stop is cleared)."""
        self._issued = False
        self._step_started_s = now_s

    def tick(self, now_s: float) -> bool:
        """Advance; returns True when the whole list is done. Raises MotionFailed."""
        while not self.done:
            step = self.steps[self.index]
            if step.kind is StepKind.WAIT:
                if not self._issued:
                    self._issued = True
                    self._step_started_s = now_s
                if now_s - self._step_started_s + 1e-9 < step.duration_s:
                    return False
                self._next(now_s)
                continue
            if not self._issued:
                self.robot.move_l(step.pose, self.speed, self.accel)
                self._issued = True
                self._step_started_s = now_s
            st = self.robot.motion_status()
            if st.state is MotionState.DONE:
                self._next(now_s)
                continue
            if st.state in (MotionState.FAILED, MotionState.STOPPED):
                raise MotionFailed(f"{step.label}: {st.state.value} {st.message}".strip())
            if now_s - self._step_started_s > self.move_timeout_s:
                raise MotionFailed(f"{step.label}: not finished after {self.move_timeout_s:.0f} s")
            return False
        return True

    def _next(self, now_s: float) -> None:
        self.index += 1
        self._issued = False
        self._step_started_s = now_s
