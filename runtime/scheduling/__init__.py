"""Scheduling policies: which placing box the robot takes next.

``make_policy(name, cfg, model=...)`` builds one by name: random, round-robin, reactive, greedy,
monte-carlo, monte-carlo-fresh, oracle (evaluation only: needs ``simulate``, a fork of the
simulated world). Each policy has ``decide_at``: "end_of_pick" (decide with the state when the
item is gripped) or "start_of_pick".

``greedy-anchored`` is greedy that keeps to the cell's best heuristic (reactive or
nearest-reactive, as the model choice estimated them on the cell's data) unless the model
predicts another box better by more than a margin (GreedyPolicy, ``ANCHOR_MARGIN``).

``monte-carlo`` is the paper's way: it plans during the pick (masked time), from the state at
the start of the pick, with a model of the longer horizon (18 s). ``monte-carlo-fresh`` runs the
same algorithm when the item is gripped, from the state then, with the greedy model (its horizon):
the batched planner needs ~0.05 s, so it no longer has to hide in the pick, and the state it
plans from is not 4-5 s old. ``monte-carlo-ops`` is monte-carlo-fresh whose rollouts draw the
operator's future operations from the operation model learned from the button presses
(runtime/learning/opmodel.py: durations and transitions) instead of uniformly from the goal set,
and in variant 2 plans to the end of the boxes' cycle, undiscounted (every box is filled in every
cycle, so what a choice changes is when each box is used against where the operator will be:
``MonteCarloPolicy._horizon``).
"""

from __future__ import annotations

from collections.abc import Callable

from runtime.scheduling.base import (
    BoxState,
    Decision,
    DecisionContext,
    GoalTable,
    NoActionAvailable,
    Policy,
)

POLICIES = ("random", "round-robin", "reactive", "nearest-reactive", "greedy", "greedy-anchored",
            "monte-carlo", "monte-carlo-fresh", "monte-carlo-ops", "oracle")

#: the policies that need a trained model
MODEL_POLICIES = ("greedy", "greedy-anchored", "monte-carlo", "monte-carlo-fresh",
                  "monte-carlo-ops")

__all__ = ["MODEL_POLICIES", "POLICIES", "BoxState", "Decision", "DecisionContext", "GoalTable",
           "NoActionAvailable", "Policy", "make_policy"]


def make_policy(name: str, cfg, model=None, seed: int = 0,
                simulate: Callable[[int], float] | None = None,
                mc_budget_s: float | None = None) -> Policy:
    from runtime.scheduling.baselines import (
        NearestReactivePolicy,
        OraclePolicy,
        RandomPolicy,
        ReactivePolicy,
        RoundRobinPolicy,
    )

    if name == "random":
        p = RandomPolicy(seed)
    elif name == "round-robin":
        p = RoundRobinPolicy()
    elif name == "reactive":
        p = ReactivePolicy(None if model is None else model.goal_table.mu)
    elif name == "nearest-reactive":
        p = NearestReactivePolicy()
    elif name in MODEL_POLICIES:
        if model is None:
            raise ValueError(f"policy {name!r} needs a trained model (--model DIR)")
        from runtime.scheduling.learned import (
            ANCHOR_MARGIN,
            GreedyPolicy,
            MonteCarloPolicy,
            anchor_of,
        )

        if name == "greedy":
            p = GreedyPolicy(model)
        elif name == "greedy-anchored":
            anchor = anchor_of(model)
            p = GreedyPolicy(model, make_policy(anchor, cfg, model, seed), ANCHOR_MARGIN)
            p.name = name
        else:
            sc = cfg.scheduler
            p = MonteCarloPolicy(model, budget_s=mc_budget_s or sc.mc_budget_s,
                                 discount=sc.mc_discount, max_depth=sc.mc_max_depth, seed=seed,
                                 decide_at="start_of_pick" if name == "monte-carlo"
                                 else "end_of_pick",
                                 human="operations" if name == "monte-carlo-ops" else "uniform",
                                 rollout="greedy" if name == "monte-carlo-ops" else "random",
                                 cycle=name == "monte-carlo-ops")
            p.name = name
    elif name == "oracle":
        if simulate is None:
            raise ValueError("the oracle needs the simulated world (evaluation only)")
        p = OraclePolicy(simulate)
    else:
        raise ValueError(f"unknown policy {name!r}; choose from {', '.join(POLICIES)}")
    if not hasattr(p, "decide_at"):
        p.decide_at = "end_of_pick"
    return p
