"""What a scheduling policy sees and returns.

A policy chooses the robot's next placing box. It sees only what the runtime can observe: the
robot TCP x_r, the human centroid x_h (or None when the tracker has no fresh estimate), the
current human operation (from the operator's button) and the goal table learned from data,
the boxes that can take an item. It never sees the safety function.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class BoxState:
    """Fill level of each placing box and which ones can take an item.

    Variant 1: a full box is replaced at once, so every box is always available.
    Variant 2: boxes are replaced only when all of them are full; the set shrinks.
    """

    capacity: np.ndarray  # (A,) int
    variant: int
    fill: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.capacity = np.asarray(self.capacity, dtype=int)
        if self.fill is None:
            self.fill = np.zeros_like(self.capacity)

    @classmethod
    def from_config(cls, cfg) -> BoxState:
        return cls(np.array([b.capacity for b in cfg.robot.boxes]), cfg.variant)

    def available(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.fill < self.capacity)]

    def available_mask(self) -> np.ndarray:
        return self.fill < self.capacity

    @property
    def all_full(self) -> bool:
        return bool((self.fill >= self.capacity).all())

    def place(self, box: int) -> None:
        if self.fill[box] >= self.capacity[box]:
            raise ValueError(f"box {box} is full")
        self.fill[box] += 1
        if self.variant == 1 and self.fill[box] >= self.capacity[box]:
            self.fill[box] = 0  # replaced at once

    def replace_all(self) -> None:
        self.fill[:] = 0

    def copy(self) -> BoxState:
        return BoxState(self.capacity.copy(), self.variant, self.fill.copy())


@dataclass(frozen=True)
class GoalTable:
    """Human goal distributions N(mu_j, sigma_j), one per operation, learned from data."""

    names: tuple[str, ...]  # operation (button) names, in index order
    mu: np.ndarray  # (J, 3)
    sigma: np.ndarray  # (J,)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def to_json(self) -> dict:
        return {"names": list(self.names), "mu_m": self.mu.tolist(),
                "sigma_m": self.sigma.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> GoalTable:
        return cls(tuple(d["names"]), np.array(d["mu_m"], dtype=float),
                   np.array(d["sigma_m"], dtype=float))


@dataclass
class DecisionContext:
    t_s: float
    x_r: np.ndarray  # (3,) robot TCP now
    x_h: np.ndarray | None  # (3,) human centroid now, None when not fresh
    h_op: int | None  # index of the current human operation (last button press)
    boxes: BoxState
    action_goals: np.ndarray  # (A, 3) g_r of every placing action
    pick_m: np.ndarray  # (3,) the pick point (where the robot returns after each place)
    h_op_elapsed_s: float | None = None  # time since that operation's button, None: unknown
    # the operator's horizontal velocity [m/s] over the last 0.5 s of 10 Hz samples, None when
    # either reading was missing (runtime.learning.features.HumanHistory)
    v_h: np.ndarray | None = None
    # an anytime policy (Monte Carlo) runs this many rollouts instead of its time budget: a
    # replay gives the count the live decision reached, so that it decides as it did live
    budget_rollouts: int | None = None

    @property
    def available(self) -> list[int]:
        return self.boxes.available()


@dataclass
class Decision:
    action: int
    scores: np.ndarray | None = None  # (A,) per-box predicted mean s (nan where unavailable)
    info: dict = field(default_factory=dict)


class Policy(Protocol):
    name: str

    def select(self, ctx: DecisionContext) -> Decision: ...


class NoActionAvailable(RuntimeError):
    pass


def require_available(ctx: DecisionContext) -> list[int]:
    avail = ctx.available
    if not avail:
        raise NoActionAvailable("no placing box can take an item (all full)")
    return avail
