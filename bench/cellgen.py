"""What the generated cells are like: per seed the layout, the operator, the safety function, and
what the random policy sees in a short simulated run (mean speed scaling s, exec time per task,
the share of ticks slowed). Prints a table, then one JSON object as the last stdout line.

    .venv/bin/python bench/cellgen.py [--seeds 1:11] [--tasks 40] [--runs 1] [--smoke]

Default: ten tuning seeds (runtime.cellgen.TUNING_SEEDS); the held-out seeds are for reports
only. The figures are counts and simulated time (no wall-clock figure): the same on any machine.
``--smoke`` (tests/bench: the code path, not the figures): seeds 1 and 2, 5 tasks.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from runtime.cellgen import draw_cell, generated_config
from runtime.episode import EpisodeRunner
from runtime.scheduling import make_policy

SMOKE_KEYS = ("cells", "random_scaling_median", "random_scaling_min", "random_scaling_max",
              "cells_scaling_below_0_9_frac", "random_exec_per_task_s_min",
              "random_exec_per_task_s_max", "per_cell")


def seed_range(text: str) -> range:
    a, _, b = text.partition(":")
    return range(int(a), int(b))


def measure(seed: int, tasks: int, runs: int) -> dict:
    cfg = generated_config(seed)
    c = draw_cell(seed)
    s_all: list[float] = []
    exec_s: list[float] = []
    for run in range(runs):
        er = EpisodeRunner(cfg, seed=run, policy_factory=lambda e, r=run: make_policy(
            "random", cfg, seed=r))
        res = er.run(tasks)
        s_all += res.s_samples
        exec_s += [t.exec_time_s for t in res.tasks]
    s = np.array(s_all)
    return {"seed": seed, "boxes": len(cfg.robot.boxes), "layout": c.layout,
            "areas": len(cfg.human.areas),
            "kinds": "/".join(a.kind for a in c.areas),
            "dwell_typical_s": c.tempo, "mix_weight": c.weight, "safety": c.safety,
            "random_scaling": round(float(s.mean()), 3),
            "slowed_ticks_pct": round(100.0 * float((s < 0.999).mean()), 1),
            "stopped_ticks_pct": round(100.0 * float((s < 0.001).mean()), 1),
            "random_exec_per_task_s": round(float(np.mean(exec_s)), 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=seed_range, default=range(1, 11), help="A:B (B excluded)")
    ap.add_argument("--tasks", type=int, default=40, help="tasks per run")
    ap.add_argument("--runs", type=int, default=1, help="runs per cell")
    ap.add_argument("--smoke", action="store_true", help="seeds 1 and 2, 5 tasks")
    args = ap.parse_args(argv)
    if args.smoke:
        args.seeds, args.tasks = range(1, 3), 5
    rows = [measure(s, args.tasks, args.runs) for s in args.seeds]
    print("| seed | boxes | areas (kinds) | typical dwell s | mix w | safety | random mean s | "
          "slowed % | stopped % | exec s/task |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['seed']} | {r['boxes']} ({r['layout']}) | {r['areas']} ({r['kinds']}) | "
              f"{r['dwell_typical_s']} | {r['mix_weight']} | {r['safety']} | "
              f"{r['random_scaling']} | {r['slowed_ticks_pct']} | {r['stopped_ticks_pct']} | "
              f"{r['random_exec_per_task_s']} |")
    ms = np.array([r["random_scaling"] for r in rows])
    ex = np.array([r["random_exec_per_task_s"] for r in rows])
    out = {"cells": len(rows), "tasks_per_run": args.tasks, "runs": args.runs,
           "random_scaling_median": round(float(np.median(ms)), 3),
           "random_scaling_min": round(float(ms.min()), 3),
           "random_scaling_max": round(float(ms.max()), 3),
           "cells_scaling_below_0_9_frac": round(float((ms < 0.9).mean()), 3),
           "random_exec_per_task_s_min": round(float(ex.min()), 2),
           "random_exec_per_task_s_max": round(float(ex.max()), 2),
           "per_cell": {str(r["seed"]): r for r in rows}}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
