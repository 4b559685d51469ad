"""Simulated operator: walks between goal areas on randomized paths, works at each, and
presses the operation's button when starting it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class HumanEvent:
    t_s: float
    op: int  # index of the operation (area) just started
    button: str


def _segment_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Distance from the origin (the robot base) to the segment a-b, horizontal plane."""
    d = b - a
    L2 = float(d @ d)
    t = 0.0 if L2 == 0 else min(1.0, max(0.0, -float(a @ d) / L2))
    return float(np.linalg.norm(a + t * d))


class SimHuman:
    """Operator model of the paper's Sec. V-A: the goal of each operation is drawn from
    N(mu_j, goal_sigma) in the horizontal plane, the path goes through a midpoint drawn from
    N(midpoint, path_midpoint_sigma); at the goal the centroid jitters (an Ornstein-Uhlenbeck
    process of std ``jitter_m``) for a dwell drawn from U(dwell_s)."""

    def __init__(self, cfg, rng: np.random.Generator, t0_s: float = 0.0) -> None:
        self.cfg = cfg
        self.rng = rng
        self.mu = np.array([a.position_m for a in cfg.areas], dtype=float)
        self.op = cfg.start_area
        self.goal = self._draw_goal(self.op)
        self.pos = self.goal.copy()
        self.offset = np.zeros(2)
        self.walking = False
        self.path: list[np.ndarray] = []
        self.speed_mps = 0.0
        # start part-way through an operation so that runs do not all start in sync
        lo, hi = cfg.areas[self.op].dwell_s
        self.work_end_s = t0_s + rng.uniform(0.0, 1.0) * rng.uniform(lo, hi)
        self.events: list[HumanEvent] = []
        self.hidden = False  # fault injection: the tracker loses the person

    def _draw_goal(self, j: int) -> np.ndarray:
        g = self.mu[j].copy()
        g[:2] += self.rng.normal(0.0, self.cfg.goal_sigma_m, 2)
        return g

    def _start_operation(self, t_s: float) -> None:
        row = self.cfg.transitions[self.op]
        self.op = int(self.rng.choice(len(row), p=row))
        self.goal = self._draw_goal(self.op)
        start = self.pos.copy()
        mid = 0.5 * (start + self.goal)
        if self.cfg.detour_m is not None and _segment_distance(start[:2], self.goal[:2]) < \
                self.cfg.keep_out_m:
            mid[:2] = self.cfg.detour_m  # around the robot's table, not through it
        mid[:2] += self.rng.normal(0.0, self.cfg.path_midpoint_sigma_m, 2)
        self.path = [mid, self.goal]
        self.walking = True
        self.events.append(HumanEvent(t_s, self.op, self.cfg.areas[self.op].button))

    def step(self, t_s: float, dt_s: float) -> None:
        """Advance to time ``t_s`` (the end of a tick of length ``dt_s``)."""
        if not self.walking and t_s >= self.work_end_s:
            self._start_operation(t_s)
        if self.walking:
            budget = self.cfg.walk_speed_mps * dt_s
            self.speed_mps = self.cfg.walk_speed_mps
            while budget > 0 and self.path:
                target = self.path[0]
                d = target - self.pos
                dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                if dist <= budget:
                    self.pos = target.copy()
                    budget -= dist
                    self.path.pop(0)
                else:
                    self.pos = self.pos + d * (budget / dist)
                    budget = 0.0
            if not self.path:
                self.walking = False
                self.offset[:] = 0.0
                lo, hi = self.cfg.areas[self.op].dwell_s
                self.work_end_s = t_s + self.rng.uniform(lo, hi)
        else:
            j = self.cfg.jitter_m
            if j > 0:
                # OU process with a 2 s time constant and stationary std j
                a = math.exp(-dt_s / 2.0)
                self.offset = a * self.offset + self.rng.normal(0.0, j * math.sqrt(1 - a * a), 2)
                prev = self.pos
                self.pos = self.goal.copy()
                self.pos[:2] += self.offset
                d = self.pos - prev
                self.speed_mps = math.sqrt(d[0] * d[0] + d[1] * d[1]) / dt_s
            else:
                self.speed_mps = 0.0

    def pop_events(self) -> list[HumanEvent]:
        ev, self.events = self.events, []
        return ev
