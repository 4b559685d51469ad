"""Scheduler speed and Monte Carlo convergence.

    .venv/bin/python bench/scheduling.py [--model MODEL_DIR] [--decisions N] [--smoke]
Without --model it collects 30 min of paper-real data and trains a model first (the scenario's
model: motion inputs, place_s). ``--smoke`` (tests/bench: the code path, not the figures): 5 min
of data, 3 epochs, 3 decisions, budgets 0.05 s (rates) and 0.02 / 0.2 s (agreement).
Last line of stdout: {"greedy_decision_ms": ..., "mc_rollouts_per_s": ...,
"mc_reference_rollouts_per_s": ..., "mc_speedup": ..., "mc_decision_agreement": ...}
- greedy_decision_ms: median time of one greedy decision over 4 boxes (one batched forward).
- mc_rollouts_per_s: rollouts (each to terminal or max depth) per second, batched Monte Carlo.
- mc_reference_rollouts_per_s: the same for a straightforward Alg. 2-4 (one thread per action,
  one torch predict call per rollout step), same model and budget, same run.
- mc_ops_rollouts_per_s: the same for monte-carlo-ops (operation-model futures, greedy rollouts).
- mc_decision_agreement: fraction of decisions (variant 2, states from simulated runs) where a
  0.1 s budget picks the same box as a 4 s budget.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.episode import EpisodeRunner  # noqa: E402
from runtime.jobs import ensure_dataset  # noqa: E402
from runtime.learning.model import SlowdownModel  # noqa: E402
from runtime.learning.train import train_from_dataset  # noqa: E402
from runtime.scheduling import make_policy  # noqa: E402
from runtime.scheduling.learned import (  # noqa: E402
    GreedyPolicy,
    MonteCarloPolicy,
    ReferenceMonteCarlo,
)

SMOKE_KEYS = ("greedy_decision_ms", "mc_rollouts_per_s", "mc_reference_rollouts_per_s",
              "mc_speedup", "mc_ops_rollouts_per_s", "mc_decision_agreement", "mc_budget_s")


def decision_states(cfg, n: int, seed: int = 0) -> list:
    """Decision contexts met in simulated variant-2 runs (random policy), copied."""
    out = []

    class Grab:
        decide_at = "start_of_pick"

        def __init__(self, er):
            self.er = er
            self.rand = make_policy("random", cfg, seed=seed)

        def select(self, ctx):
            ctx.boxes = ctx.boxes.copy()
            out.append(ctx)
            return self.rand.select(ctx)

    r = 0
    while len(out) < n:
        EpisodeRunner(cfg, seed=seed + r, policy_factory=Grab).run(12)
        r += 1
    return out[:n]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model")
    ap.add_argument("--decisions", type=int, default=30)
    ap.add_argument("--smoke", action="store_true",
                    help="5 min of data, 3 epochs, 3 decisions, short budgets")
    args = ap.parse_args()
    cfg = load_scenario("paper-real").with_variant(2)
    minutes, reps, budget, agree_budgets = 30.0, 20, 1.0, (0.1, 4.0)
    if args.smoke:
        minutes, reps, budget, agree_budgets = 5.0, 2, 0.05, (0.02, 0.2)
        args.decisions = 3
        cfg = replace(cfg, learning=replace(cfg.learning, max_epochs=3))
    tmp = None
    if args.model:
        model = SlowdownModel.load(args.model, cfg)
    else:
        tmp = tempfile.TemporaryDirectory()
        ensure_dataset(cfg, Path(tmp.name) / "data", minutes, seed=5)
        train_from_dataset(Path(tmp.name) / "data", cfg, Path(tmp.name) / "model",
                           horizon_s=cfg.learning.mc_horizon_s)
        model = SlowdownModel.load(Path(tmp.name) / "model", cfg)
    states = decision_states(cfg, args.decisions)

    greedy = GreedyPolicy(model)
    full = [c for c in states if len(c.available) == 4] or states
    times = []
    for _ in range(reps):
        for c in full:
            t0 = time.perf_counter()
            greedy.select(c)
            times.append(time.perf_counter() - t0)
    greedy_ms = float(np.median(times) * 1e3)

    fast = MonteCarloPolicy(model, budget_s=budget, seed=1)
    ref = ReferenceMonteCarlo(model, budget_s=budget, seed=1)
    fast.select(states[0])
    fast_rate = fast.last_rollouts / budget
    ref.select(states[0])
    ref_rate = ref.last_rollouts / budget
    # monte-carlo-ops: operation-model futures and greedy rollouts (same budget)
    ops = MonteCarloPolicy(model, budget_s=budget, seed=1, human="operations", rollout="greedy",
                           decide_at="end_of_pick")
    ops.select(states[0])
    ops_rate = ops.last_rollouts / budget

    agree = 0
    for i, c in enumerate(states):
        a = MonteCarloPolicy(model, budget_s=agree_budgets[0], seed=100 + i).select(c).action
        b = MonteCarloPolicy(model, budget_s=agree_budgets[1], seed=200 + i).select(c).action
        agree += a == b
    if tmp is not None:
        tmp.cleanup()
    print(json.dumps({
        "greedy_decision_ms": round(greedy_ms, 4),
        "mc_rollouts_per_s": round(fast_rate),
        "mc_reference_rollouts_per_s": round(ref_rate),
        "mc_speedup": round(fast_rate / max(ref_rate, 1e-9), 1),
        "mc_ops_rollouts_per_s": round(ops_rate),
        "mc_decision_agreement": round(agree / len(states), 3),
        "decisions": len(states),
        "mc_budget_s": budget,
        "mc_agreement_budgets_s": list(agree_budgets),
    }))


if __name__ == "__main__":
    main()
