"""The scenario suite: per cell and variant, the best learned policy against random, reactive
and the oracle (runtime/experiments/suite.py), on a data set of the size the demo uses.

    .venv/bin/python bench/suite.py [--out out/bench-suite] [--minutes 180] [--runs 20]
                                    [--scenarios a,b] [--variants 1,2] [--tasks N]
                                    [--max-epochs N] [--smoke]

Data sets and models are kept under --out and reused, so a second run only evaluates
(~40-60 min for the whole suite on 2 cores from scratch). Seeded: data seed 0, evaluation
runs from seed 1000. Last line of stdout:
{"scenarios": {NAME: {"v1": {"best_learned": P, "learned_vs_reactive": x, "learned_vs_random": y,
 "oracle_gain_share": z, "reactive_vs_random": r}, "v2": {...}}}, "targets": {...},
 "elapsed_s": ...}
Targets (issue 13): paper-real learned_vs_reactive <= 0.85 in v1 and v2, oracle_gain_share >=
0.80 in v1 and >= 0.70 in v2, reactive_vs_random >= 0.95 there; every cell
learned_vs_reactive <= 1.00. ``targets`` says which hold. ``--smoke`` (tests/bench: the code
path, not the figures): paper-real only, 5 min of data, 3 epochs, 2 runs of 3 tasks, variant 1.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.experiments.suite import SUITE, format_suite, run_suite  # noqa: E402

SMOKE_KEYS = ("scenarios", "targets", "minutes", "runs", "elapsed_s")
KEYS = ("best_learned", "learned_vs_reactive", "learned_vs_random", "oracle_gain_share",
        "reactive_vs_random")


def targets(doc: dict) -> dict:
    out = {}
    busy = doc["scenarios"].get("paper-real", {})
    for v, share in (("v1", 0.80), ("v2", 0.70)):
        s = busy.get(v)
        if s is None:
            continue
        out[f"paper-real {v} learned_vs_reactive <= 0.85"] = s["learned_vs_reactive"] <= 0.85
        out[f"paper-real {v} oracle_gain_share >= {share:.2f}"] = (
            s["oracle_gain_share"] is not None and s["oracle_gain_share"] >= share)
        out[f"paper-real {v} reactive_vs_random >= 0.95"] = s["reactive_vs_random"] >= 0.95
    out["every cell learned_vs_reactive <= 1.00"] = all(
        s["learned_vs_reactive"] <= 1.0 for e in doc["scenarios"].values()
        for k, s in e.items() if k in ("v1", "v2"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="out/bench-suite")
    ap.add_argument("--minutes", type=float, default=180.0)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--scenarios", default=",".join(SUITE))
    ap.add_argument("--variants", default="1,2")
    ap.add_argument("--tasks", type=int, help="tasks per run (default: each scenario's)")
    ap.add_argument("--max-epochs", type=int, help="cap the trainings (default: the scenarios')")
    ap.add_argument("--smoke", action="store_true", help="paper-real, 5 min of data, 3 epochs, "
                    "2 runs of 3 tasks, variant 1")
    a = ap.parse_args()
    if a.smoke:
        a.scenarios, a.minutes, a.runs, a.variants, a.tasks, a.max_epochs = (
            "paper-real", 5.0, 2, "1", 3, 3)
    doc = run_suite(Path(a.out), a.scenarios.split(","), a.minutes, a.runs, 1000,
                    tuple(int(v) for v in a.variants.split(",")), tasks=a.tasks,
                    max_epochs=a.max_epochs,
                    log=lambda m: print(m, file=sys.stderr, flush=True))
    print(format_suite(doc))
    short = {n: {k: {f: s[f] for f in KEYS} for k, s in e.items() if k in ("v1", "v2")}
             for n, e in doc["scenarios"].items()}
    print(json.dumps({"scenarios": short, "targets": targets(doc),
                      "minutes": a.minutes, "runs": a.runs, "elapsed_s": doc["elapsed_s"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
