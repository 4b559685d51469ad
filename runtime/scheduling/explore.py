"""A bounded exploration share: so that the data a cell records in operation keeps covering the
boxes its policy would not choose.

A cell that executes a learned policy records its 10 Hz samples, and those samples are the
data a retraining learns from (runtime/learning/retrain.py). But a greedy policy places into
the box it predicts best; the states it never chooses are never observed again, and after a
change of the cell the model cannot learn that a box it avoids has become the better one.
:class:`Exploration` replaces, with probability ``epsilon``, the policy's box by another
available box drawn uniformly, and never lets the explored decisions exceed ``max_fraction`` of
the decisions taken (counted since the session started; the bound holds at every decision,
not just on average).

It is applied by the controller to the decision it takes, after the policy decided (so a
stream replay checks the policy's box against the recorded one, then explores exactly as
live: the draws come from a generator seeded by the session's seed and the number of the
decision). An explored decision carries ``info["explore"] = "epsilon"`` and
``info["policy_box"]`` (the policy's choice), which the decision record (the ``decision``
event) keeps. Off by default (``epsilon = 0``): the station's ``[learning] explore_epsilon``
and ``explore_max_fraction`` switch it on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from runtime.scheduling.base import Decision


@dataclass
class Exploration:
    epsilon: float = 0.0  # probability of exploring a decision
    max_fraction: float = 0.1  # never more than this share of the decisions taken
    seed: int = 0
    decisions: int = field(default=0, init=False)
    explored: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"explore epsilon must be in [0, 1], not {self.epsilon}")
        if not 0.0 <= self.max_fraction <= 1.0:
            raise ValueError(f"explore max_fraction must be in [0, 1], not {self.max_fraction}")

    @property
    def enabled(self) -> bool:
        return self.epsilon > 0.0 and self.max_fraction > 0.0

    @property
    def share(self) -> float:
        return self.explored / self.decisions if self.decisions else 0.0

    def apply(self, d: Decision, available: list[int]) -> Decision:
        """The decision to take: ``d``, or another box of ``available`` (module doc)."""
        n = self.decisions
        self.decisions += 1
        if not self.enabled:
            return d
        others = [a for a in available if a != d.action]
        rng = np.random.default_rng([self.seed, 7907, n])
        if not others or rng.random() >= self.epsilon:
            return d
        if self.explored + 1 > self.max_fraction * self.decisions:
            return d  # the bound: at most max_fraction of the decisions so far
        self.explored += 1
        box = int(others[int(rng.integers(len(others)))])
        return Decision(box, d.scores, {**d.info, "explore": "epsilon",
                                        "policy_box": int(d.action)})

    def status(self) -> dict:
        return {"epsilon": self.epsilon, "max_fraction": self.max_fraction,
                "decisions": self.decisions, "explored": self.explored,
                "share": round(self.share, 4)}
