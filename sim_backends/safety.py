"""Safety functions of the simulated world: s(x_r, x_h) in [0, 1].

These stand in for the cell's real safety system, whose logic the runtime does not know. Only
the simulators (the in-process cell and the UR controller emulator) evaluate them; the
scheduler and the learner never import this module.
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod

import numpy as np


class SafetyFunction(ABC):
    """Speed scaling as a function of the robot TCP and the human centroid positions."""

    def __init__(self, planar: bool = False) -> None:
        self.planar = planar

    def distance(self, x_r, x_h) -> float:
        dx, dy = x_r[0] - x_h[0], x_r[1] - x_h[1]
        if self.planar:
            return math.sqrt(dx * dx + dy * dy)
        dz = x_r[2] - x_h[2]
        return math.sqrt(dx * dx + dy * dy + dz * dz)

    @abstractmethod
    def of_distance(self, d_m: float, human_speed_mps: float = 0.0) -> float: ...

    def __call__(self, x_r, x_h, human_speed_mps: float = 0.0) -> float:
        return self.of_distance(self.distance(x_r, x_h), human_speed_mps)

    def of_distances(self, d_m: np.ndarray) -> np.ndarray:
        return np.array([self.of_distance(float(d)) for d in np.ravel(d_m)]).reshape(np.shape(d_m))


class StaircaseSafety(SafetyFunction):
    """The paper's Eq. (7): s = levels[i] when d is in [thresholds[i-1], thresholds[i])."""

    def __init__(self, levels, thresholds_m, inflation: float = 1.0, planar: bool = False):
        super().__init__(planar)
        if len(thresholds_m) != len(levels) - 1:
            raise ValueError("staircase needs len(levels) - 1 thresholds")
        self.levels = [float(v) for v in levels]
        self.thresholds_m = [float(t) * inflation for t in thresholds_m]

    def of_distance(self, d_m: float, human_speed_mps: float = 0.0) -> float:
        return self.levels[bisect.bisect_right(self.thresholds_m, d_m)]

    def of_distances(self, d_m: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(np.asarray(self.thresholds_m), d_m, side="right")
        return np.asarray(self.levels)[idx]


class SpeedSeparationSafety(SafetyFunction):
    """A continuous speed-and-separation-monitoring style function: the separation left after
    the distance the human covers in the reaction time, mapped linearly from d_stop (s = 0) to
    d_full (s = 1). Used to test that the method does not depend on a staircase."""

    def __init__(self, d_stop_m: float, d_full_m: float, reaction_time_s: float = 0.3,
                 inflation: float = 1.0, planar: bool = False):
        super().__init__(planar)
        self.d_stop_m = d_stop_m * inflation
        self.d_full_m = d_full_m * inflation
        self.reaction_time_s = reaction_time_s

    def of_distance(self, d_m: float, human_speed_mps: float = 0.0) -> float:
        sep = d_m - human_speed_mps * self.reaction_time_s
        v = (sep - self.d_stop_m) / (self.d_full_m - self.d_stop_m)
        return 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)


def make_safety(cfg) -> SafetyFunction:
    """Build the safety function described by a :class:`runtime.config.SafetyConfig`-like
    object (duck-typed so that drivers and simulators need not import runtime)."""
    planar = cfg.distance == "planar"
    if cfg.kind == "staircase":
        return StaircaseSafety(cfg.levels, cfg.thresholds_m, cfg.inflation, planar)
    if cfg.kind == "ssm":
        return SpeedSeparationSafety(cfg.d_stop_m, cfg.d_full_m, cfg.reaction_time_s,
                                     cfg.inflation, planar)
    raise ValueError(f"unknown safety function kind {cfg.kind!r}")
