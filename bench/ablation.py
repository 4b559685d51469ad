"""Which inputs and which target: greedy with the paper's model and with each change to it, on
the same data set and against the same operator runs.

    .venv/bin/python bench/ablation.py [--scenario paper-real] [--minutes 180] [--runs 20]
                                       [--variants 1,2] [--out out/bench-ablation]
                                       [--tasks N] [--max-epochs N] [--smoke]

Four models on one data set (seed 0): the paper's (12 inputs, mean s over the scenario's
horizon), motion inputs with the paper's target, the paper's inputs with the place-time
target, and both changes (the scenario's model on paper-real); greedy on each, monte-carlo-ops
on the last, beside random, reactive and the oracle. Data set and models are kept under --out
and reused. ``--smoke`` (tests/bench: the code path, not the figures): 5 min of data, 3 epochs,
2 runs of 3 tasks, variant 1. Last line of stdout:
{"scenario": ..., "v1": {LABEL: {"exec_time_s", "vs_random", "vs_reactive",
 "oracle_gain_share"}}, "v2": {...}, "test_mse": {MODEL: ...}, "elapsed_s": ...}
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.experiments.evaluation import evaluate, format_table  # noqa: E402
from runtime.experiments.suite import summarize  # noqa: E402
from runtime.jobs import ModelSpec, ensure_dataset, ensure_models  # noqa: E402

SPECS = {
    "paper": ModelSpec("model-paper", {"features": "paper", "target": "mean_s"}),
    "motion": ModelSpec("model-motion-mean", {"features": "motion", "target": "mean_s"}),
    "place": ModelSpec("model-paper-place", {"features": "paper", "target": "place_s"}),
    "both": ModelSpec("model-motion-place", {"features": "motion", "target": "place_s"}),
}
SMOKE_KEYS = ("scenario", "v1", "test_mse", "elapsed_s")
LABELS = {"greedy[paper]": "paper", "greedy[+motion]": "motion", "greedy[+place_s]": "place",
          "greedy[+motion+place_s]": "both", "monte-carlo-ops[+motion+place_s]": "both"}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper-real")
    ap.add_argument("--minutes", type=float, default=180.0)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--variants", default="1,2")
    ap.add_argument("--out", default="out/bench-ablation")
    ap.add_argument("--tasks", type=int, help="tasks per run (default: the scenario's)")
    ap.add_argument("--max-epochs", type=int, help="cap the trainings (default: the scenario's)")
    ap.add_argument("--smoke", action="store_true",
                    help="5 min of data, 3 epochs, 2 runs of 3 tasks, variant 1")
    a = ap.parse_args()
    if a.smoke:
        a.minutes, a.runs, a.variants, a.tasks, a.max_epochs = 5.0, 2, "1", 3, 3
    t0 = time.perf_counter()

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    cfg = load_scenario(a.scenario)
    if a.max_epochs:
        cfg = replace(cfg, learning=replace(cfg.learning, max_epochs=a.max_epochs))
    out = Path(a.out) / cfg.name
    data = ensure_dataset(cfg, out / "data", a.minutes, seed=0, log=log)
    dirs = ensure_models(cfg, data, out, list(SPECS.values()), log=log)
    models = {k: str(dirs[s.name]) for k, s in SPECS.items()}
    mse = {k: json.loads((Path(p) / "model.json").read_text())["test_mse"]
           for k, p in models.items()}
    labels = ["random", "reactive", *LABELS, "oracle"]
    doc: dict = {"scenario": cfg.name, "minutes": a.minutes, "runs": a.runs, "test_mse": mse}
    for v in (int(x) for x in a.variants.split(",")):
        stats = evaluate(cfg.with_variant(v), labels, models, runs=a.runs, seed=1000,
                         tasks_per_run=a.tasks, mc_budget_s=0.05,
                         model_for={**LABELS, "reactive": "paper"},
                         aliases={k: k.split("[")[0] for k in LABELS}, progress=True,
                         log=lambda m, v=v: log(f"v{v} {m}"))
        print(format_table(stats, None, f"{cfg.name}, variant {v}: {a.runs} runs"))
        s = summarize(stats)
        doc[f"v{v}"] = {k: {f: p[f] for f in ("exec_time_s", "vs_random", "vs_reactive",
                                               "oracle_gain_share")}
                        for k, p in s["policies"].items()}
    doc["elapsed_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
