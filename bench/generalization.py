"""Does the learning win on cells nobody tuned it for? The suite's protocol on generated cells
(runtime/experiments/generalization.py): per cell 180 min of random-policy data, the model
chosen from that data alone, 20 runs x the cell's tasks per policy against the same operator
runs, both variants; the off-policy estimates from the collection against the simulator.

    .venv/bin/python bench/generalization.py [--seeds 10000:10020] [--out out/bench-gen]
        [--minutes 180] [--runs 20] [--variants 1,2] [--tasks N] [--max-epochs N]
        [--cluster local|auto|ray://HOST:PORT] [--smoke]

Default: the first 20 held-out seeds (runtime.cellgen.HELDOUT_SEEDS), which nothing is chosen
on: run them only to report. Develop on the tuning range (e.g. --seeds 1:11). Data sets and
models are kept under --out and reused. A long run (an hour or more on 2 cores). Last line of
stdout:
{"cells": N, "v1": {"learned_vs_best_heuristic_mean": x, "cells_with_headroom": h,
 "learned_beats_best_heuristic_frac": f, "learned_worse_than_best_heuristic": n,
 "oracle_gain_share_mean": z}, "v2": {...}, "ope": {"abs_error_pct_mean": e,
 "same_recommendation_frac": r}, "per_cell": {...}, "targets": {...}}
``--smoke`` (tests/bench: the code path, not the figures): one tuning cell, 45 min of data,
3 epochs, 2 runs of 4 tasks.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.cellgen import HELDOUT_SEEDS  # noqa: E402
from runtime.experiments.generalization import run_generalization  # noqa: E402

SMOKE_KEYS = ("cells", "v1", "ope", "per_cell", "targets", "elapsed_s")


def targets(doc: dict) -> dict:
    """The issue's targets on the held-out cells (which hold)."""
    out = {}
    for v, share in (("v1", 0.80), ("v2", 0.65)):
        s = doc.get(v)
        if s is None:
            continue
        out[f"{v} learned worse than the best heuristic on no cell"] = (
            s["learned_worse_than_best_heuristic"] == 0)
        f = s["learned_beats_best_heuristic_frac"]
        out[f"{v} learned beats it on >= 70% of the cells with headroom"] = (
            f is not None and f >= 0.70)
        z = s["oracle_gain_share_mean"]
        out[f"{v} oracle_gain_share_mean >= {share:.2f}"] = z is not None and z >= share
    o = doc.get("ope")
    if o:
        out["ope abs_error_pct_mean <= 5"] = o["abs_error_pct_mean"] <= 5.0
        out["ope same_recommendation_frac >= 0.90"] = o["same_recommendation_frac"] >= 0.90
    return out


def seed_list(text: str) -> list[int]:
    if ":" in text:
        a, _, b = text.partition(":")
        return list(range(int(a), int(b)))
    return [int(v) for v in text.split(",") if v.strip()]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default=f"{HELDOUT_SEEDS.start}:{HELDOUT_SEEDS.start + 20}",
                    help="A:B (a range) or a comma-separated list of cell seeds")
    ap.add_argument("--out", default="out/bench-gen")
    ap.add_argument("--minutes", type=float, default=180.0)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--variants", default="1,2")
    ap.add_argument("--tasks", type=int, help="tasks per run (default: each cell's)")
    ap.add_argument("--max-epochs", type=int)
    ap.add_argument("--workers", type=int)
    ap.add_argument("--cluster", default="local")
    ap.add_argument("--smoke", action="store_true")
    a = ap.parse_args()
    seeds = seed_list(a.seeds)
    minutes, runs, tasks, epochs = a.minutes, a.runs, a.tasks, a.max_epochs
    if a.smoke:
        seeds, minutes, runs, tasks, epochs = [1], 45.0, 2, 4, 3
    variants = tuple(int(v) for v in a.variants.split(","))

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    doc = run_generalization(seeds, Path(a.out), minutes=minutes, runs=runs, variants=variants,
                             tasks=tasks, max_epochs=epochs, workers=a.workers,
                             cluster=a.cluster, log=log)
    doc["targets"] = targets(doc)
    held = [s for s in seeds if s in HELDOUT_SEEDS]
    doc["seed_range"] = ("held-out" if len(held) == len(seeds) else
                         "tuning" if not held else "mixed")
    for name, c in doc["per_cell"].items():
        row = [f"{name:<10}"]
        for v in variants:
            f = c.get(f"v{v}")
            if f:
                row.append(f"v{v} {f['learned']} {f['learned_s']:.1f} s vs {f['best_heuristic']} "
                           f"{f['best_heuristic_s']:.1f} s ({f['verdict']}), oracle "
                           f"{f['oracle_s']:.1f} s, share {f['oracle_gain_share']}")
        if "ope" in c:
            row.append(f"ope err {max(c['ope']['abs_error_pct'].values()):.1f}% max")
        row.append(f"model {c['model_choice']}")
        log("  ".join(row))
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
