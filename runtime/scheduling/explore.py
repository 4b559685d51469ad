"""A bounded exploration share: so that the data a cell records in operation keeps covering the
boxes its policy would not choose.

A cell that executes a learned policy records its 10 Hz samples, and those samples are the
data a retraining learns from (runtime/learning/retrain.py). But a greedy policy places into
the box it predicts best; the states it never chooses are never observed again, and after a
change of the cell the model cannot learn that a box it avoids has become the better one (nor
rank the boxes it does not choose). :class:`Exploration` replaces, with probability
``epsilon``, the policy's box by another available box drawn uniformly; and after a drift alarm
(the model no longer fits the cell: the ``model_drift`` event) with ``drift_epsilon`` for
``drift_min`` cell minutes, the time a retraining needs data of the changed cell.

The bound: of any ``window`` consecutive decisions (default 50), at most ``max_fraction`` are
explored, whatever epsilon; so over a shift the explored share never exceeds ``max_fraction``
by more than one window's rounding.

It is applied by the controller to the decision it takes, after the policy decided, so a
stream replay checks the policy's box against the recorded one, then explores exactly as
live: the draws come from a generator seeded by the session's seed and the number of the
decision, and the drift boost starts at the recorded drift event. An explored decision carries
``info["explore"]`` (``"epsilon"``, or ``"drift"`` while boosted) and ``info["policy_box"]``
(the policy's choice), which the decision record (the ``decision`` event) keeps. The
probability in force at a decision (0 where the window is full) is
:meth:`Exploration.epsilon_in_force`, and :func:`mixed_probabilities` each box's probability
under the policy and its exploration: what the decision records keep for off-policy evaluation
(runtime/collect.py, runtime/ope.py). Off by
default (``epsilon = drift_epsilon = 0``): the station's ``[learning] explore_epsilon``,
``explore_drift_epsilon``, ``explore_drift_min`` and ``explore_max_fraction`` set it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from runtime.scheduling.base import Decision


@dataclass
class Exploration:
    epsilon: float = 0.0  # probability of exploring a decision
    max_fraction: float = 0.1  # at most this share of any `window` consecutive decisions
    seed: int = 0
    drift_epsilon: float = 0.0  # after a drift alarm, for drift_min cell minutes
    drift_min: float = 30.0
    window: int = 50
    decisions: int = field(default=0, init=False)
    explored: int = field(default=0, init=False)
    boosted_until_s: float = field(default=-1.0, init=False)
    _recent: deque = field(default=None, init=False, repr=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        for name in ("epsilon", "max_fraction", "drift_epsilon"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"explore {name} must be in [0, 1], not {v}")
        if self.window < 1:
            raise ValueError(f"explore window must be >= 1, not {self.window}")
        self._recent = deque(maxlen=self.window - 1)

    @property
    def enabled(self) -> bool:
        return max(self.epsilon, self.drift_epsilon) > 0.0 and self.max_fraction > 0.0

    @property
    def share(self) -> float:
        return self.explored / self.decisions if self.decisions else 0.0

    def on_event(self, rec: dict) -> None:
        """A controller event (a listener): a drift alarm boosts exploration for a while."""
        if rec["kind"] == "model_drift" and self.drift_epsilon > 0.0:
            self.boosted_until_s = rec["t_s"] + 60.0 * self.drift_min

    def epsilon_in_force(self, available: list[int], t_s: float | None = None) -> float:
        """The probability that the next :meth:`apply` explores (replaces the policy's box),
        without drawing anything: 0 where the window's bound is reached or only one box is
        available. What a decision record logs (runtime/collect.py), for off-policy
        evaluation: the probability actually in force at that decision."""
        boosted = t_s is not None and t_s <= self.boosted_until_s
        eps = max(self.epsilon, self.drift_epsilon) if boosted else self.epsilon
        if eps <= 0.0 or len(available) < 2:
            return 0.0
        if sum(self._recent) + 1 > self.max_fraction * self.window:
            return 0.0
        return float(eps)

    def apply(self, d: Decision, available: list[int], t_s: float | None = None) -> Decision:
        """The decision to take at cell time ``t_s``: ``d``, or another box of
        ``available`` (module doc)."""
        n = self.decisions
        self.decisions += 1
        boosted = t_s is not None and t_s <= self.boosted_until_s
        eps = max(self.epsilon, self.drift_epsilon) if boosted else self.epsilon
        take = False
        others = [a for a in available if a != d.action]
        if eps > 0.0 and others:
            rng = np.random.default_rng([self.seed, 7907, n])
            if rng.random() < eps and sum(self._recent) + 1 <= self.max_fraction * self.window:
                take = True
                box = int(others[int(rng.integers(len(others)))])
        self._recent.append(take)
        if not take:
            return d
        self.explored += 1
        return Decision(box, d.scores, {**d.info, "explore": "drift" if boosted and
                                        eps > self.epsilon else "epsilon",
                                        "policy_box": int(d.action)})

    def status(self) -> dict:
        return {"epsilon": self.epsilon, "drift_epsilon": self.drift_epsilon,
                "max_fraction": self.max_fraction, "window": self.window,
                "decisions": self.decisions, "explored": self.explored,
                "share": round(self.share, 4), "boosted_until_s": (
                    None if self.boosted_until_s < 0 else round(self.boosted_until_s, 1))}


def mixed_probabilities(base: list[float], epsilon: float) -> list[float]:
    """The probability of each available box when a policy that chooses them with ``base``
    (aligned with the available boxes, summing to 1) is explored with probability ``epsilon``
    (its box replaced by one of the others, drawn uniformly)."""
    p = np.asarray(base, dtype=float)
    n = len(p)
    if n < 2 or epsilon <= 0.0:
        return [float(v) for v in p]
    q = p * (1.0 - epsilon) + (1.0 - p) * epsilon / (n - 1)
    return [float(v) for v in q / q.sum()]


def policy_probabilities(policy, available: list[int], d: Decision, ctx=None) -> list[float]:
    """The probability of each of ``available`` under ``policy`` at the decision ``d`` it took:
    a stochastic policy says it (``probabilities(ctx)``, e.g. random: uniform); a deterministic
    one chose ``d.action`` with probability 1. A controller's wrapper (``.policy``) is looked
    through unless it fell back to its own rule (``d.info["fallback"]``)."""
    inner = policy
    if getattr(policy, "policy", None) is not None and "fallback" not in d.info:
        inner = policy.policy
    f = getattr(inner, "probabilities", None)
    if f is not None and "fallback" not in d.info:
        return [float(v) for v in f(available)]
    return [1.0 if a == d.action else 0.0 for a in available]
