"""The paper's baselines: random, round-robin, reactive; and the evaluation-only oracle."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from runtime.scheduling.base import Decision, DecisionContext, require_available


class RandomPolicy:
    """The next box is drawn uniformly among the available ones (also the collect policy)."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def select(self, ctx: DecisionContext) -> Decision:
        avail = require_available(ctx)
        return Decision(int(self.rng.choice(avail)))

    def probabilities(self, available: list[int]) -> list[float]:
        """Uniform over the available boxes (for the decision records)."""
        return [1.0 / len(available)] * len(available)


class RoundRobinPolicy:
    """Boxes in order, first to last, full ones skipped."""

    name = "round-robin"

    def __init__(self) -> None:
        self.last = -1

    def select(self, ctx: DecisionContext) -> Decision:
        avail = set(require_available(ctx))
        n = len(ctx.action_goals)
        for k in range(1, n + 1):
            a = (self.last + k) % n
            if a in avail:
                self.last = a
                return Decision(a)
        raise AssertionError("unreachable: avail is not empty")


class ReactivePolicy:
    """The box furthest from the human position now. Without a fresh human estimate it falls
    back to the box furthest from the current operation's goal, then to round-robin."""

    name = "reactive"

    def __init__(self, goal_mu: np.ndarray | None = None) -> None:
        self.goal_mu = goal_mu
        self._rr = RoundRobinPolicy()

    def select(self, ctx: DecisionContext) -> Decision:
        avail = require_available(ctx)
        ref = ctx.x_h
        if ref is None and self.goal_mu is not None and ctx.h_op is not None:
            ref = self.goal_mu[ctx.h_op]
        if ref is None:
            d = self._rr.select(ctx)
            d.info["fallback"] = "round-robin (no human estimate)"
            return d
        dist = np.linalg.norm(ctx.action_goals[avail] - ref, axis=1)
        return Decision(avail[int(np.argmax(dist))])


class NearestReactivePolicy:
    """A heuristic that knows the cell's geometry: among the boxes nearest to the pick point
    (their distance within ``tolerance_m`` of the nearest one's: the shortest place motions),
    the one furthest from the human now (reactive's rule); without a fresh human estimate, the
    first of them. Not one of the paper's baselines: it says how much of a learned scheduler's
    margin a cell's layout alone explains."""

    name = "nearest-reactive"

    def __init__(self, tolerance_m: float = 0.05) -> None:
        self.tolerance_m = tolerance_m

    def select(self, ctx: DecisionContext) -> Decision:
        avail = np.array(require_available(ctx))
        d0 = np.linalg.norm(ctx.action_goals[avail] - ctx.pick_m, axis=1)
        near = avail[d0 <= d0.min() + self.tolerance_m]
        if ctx.x_h is None:
            d = Decision(int(near[0]))
            d.info["fallback"] = "nearest box (no human estimate)"
            return d
        dist = np.linalg.norm(ctx.action_goals[near] - ctx.x_h, axis=1)
        return Decision(int(near[int(np.argmax(dist))]))


class OraclePolicy:
    """Evaluation only: tries every available box on a fork of the simulated world (true safety
    function, true future human motion) and takes the one whose place action ends soonest.
    The upper bound of a one-step scheduler."""

    name = "oracle"

    def __init__(self, simulate: Callable[[int], float]) -> None:
        self.simulate = simulate  # action -> duration of its place action in seconds

    def select(self, ctx: DecisionContext) -> Decision:
        avail = require_available(ctx)
        scores = np.full(len(ctx.action_goals), np.nan)
        for a in avail:
            scores[a] = -self.simulate(a)
        return Decision(int(np.nanargmax(scores)), scores)
