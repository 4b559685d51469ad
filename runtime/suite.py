"""`hrc-cell suite`: which policy for which cell. Collects, trains and evaluates every cell of
the scenario suite and prints one table.

Per scenario: a random-policy data set, the scenario's model (its ``[learning]`` table: on
paper-real the motion inputs and the place-time target) and the paper's model (12 inputs,
mean s over the horizon), trained side by side; then, per variant, every policy against the
same seeded operator runs: the heuristics (random, round-robin, reactive: no data, no
training), the learned ones (greedy-paper: Alg. 1 on the paper's model; greedy and
monte-carlo-ops on the scenario's model) and the oracle (the one-step upper bound, evaluation
only). Per policy: the execution time per task, as a fraction of random's and of reactive's,
and the share of the oracle's gain over random; per scenario and variant the best learned
policy and the recommendation (:func:`runtime.evaluation.recommend`), which says plainly when a
heuristic is as good.

Data sets and models are kept under the output directory and reused (``runtime.jobs``), so a
second call only evaluates.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from runtime.config import load_scenario
from runtime.jobs import CELL_MODEL, PAPER_MODEL, ensure_dataset, ensure_models

#: the packaged cells of the suite (README, "Scenarios", says how they differ)
SUITE = ("paper-real", "paper-real-calm", "cyclic-line", "crossing")
POLICIES = ("random", "round-robin", "reactive", "greedy-paper", "greedy", "monte-carlo-ops",
            "oracle")
LEARNED = ("greedy-paper", "greedy", "monte-carlo-fresh", "monte-carlo-ops")
ALIASES = {"greedy-paper": "greedy"}
MODEL_FOR = {"greedy-paper": "paper", "greedy": "main", "monte-carlo-fresh": "main",
             "monte-carlo-ops": "main"}


def summarize(stats: dict) -> dict:
    """The figures of one scenario and variant from its PolicyStats."""
    from runtime.evaluation import EVALUATION_ONLY, HEURISTICS, recommend

    t = {k: v.to_json()["exec_time_s_mean"] for k, v in stats.items()}
    r, re_, o = t["random"], t["reactive"], t.get("oracle")
    learned = {k: v for k, v in t.items() if k not in HEURISTICS + EVALUATION_ONLY}
    best = min(learned, key=learned.get)
    gain = (r - o) if o is not None else None

    def share(e: float) -> float | None:
        return round((r - e) / gain, 4) if gain and gain > 1e-9 else None

    pol = {k: {"exec_time_s": round(e, 3), "vs_random": round(e / r, 4),
               "vs_reactive": round(e / re_, 4), "oracle_gain_share": share(e),
               "scaling_mean": stats[k].to_json()["scaling_mean"]} for k, e in t.items()}
    return {"best_learned": best, "learned_vs_reactive": round(learned[best] / re_, 4),
            "learned_vs_random": round(learned[best] / r, 4),
            "oracle_gain_share": share(learned[best]),
            "reactive_vs_random": round(re_ / r, 4), "policies": pol,
            "recommendation": recommend(stats)}


def run_suite(out: Path, scenarios: list[str] | None = None, minutes: float = 180.0,
              runs: int = 20, seed: int = 1000, variants: tuple[int, ...] = (1, 2),
              tasks: int | None = None, data_seed: int = 0, mc_budget_s: float = 0.05,
              workers: int | None = None, policies: tuple[str, ...] = POLICIES,
              max_epochs: int | None = None,
              log: Callable[[str], None] = print) -> dict:
    """Collect, train and evaluate each scenario (see the module); returns the JSON document,
    also written to ``out/suite.json``. ``max_epochs`` caps the trainings (a quick look; the
    scenarios' own ``learning.max_epochs`` otherwise)."""
    from dataclasses import replace

    from runtime.evaluation import evaluate

    t0 = time.perf_counter()
    names = list(scenarios or SUITE)
    cfgs = [load_scenario(n) for n in names]  # a bad name fails before any work
    if max_epochs is not None:
        cfgs = [replace(c, learning=replace(c.learning, max_epochs=max_epochs)) for c in cfgs]
    out.mkdir(parents=True, exist_ok=True)
    doc: dict = {"scenarios": {}, "minutes": minutes, "runs": runs, "seed": seed,
                 "data_seed": data_seed, "variants": list(variants), "policies": list(policies)}
    for i, cfg in enumerate(cfgs):
        base = out / cfg.name
        log(f"suite [{i + 1}/{len(cfgs)}] {cfg.name}: {cfg.description}")
        data = ensure_dataset(cfg, base / "data", minutes, data_seed, log=log)
        dirs = ensure_models(cfg, data, base, [CELL_MODEL, PAPER_MODEL], log=log)
        models = {"main": str(dirs[CELL_MODEL.name]), "paper": str(dirs[PAPER_MODEL.name])}
        entry = {"description": cfg.description, "source": cfg.source,
                 "features": cfg.learning.features, "target": cfg.learning.target}
        for v in variants:
            ev = cfg.with_variant(v)
            stats = evaluate(ev, list(policies), models, runs=runs, seed=seed,
                             tasks_per_run=tasks, mc_budget_s=mc_budget_s, workers=workers,
                             model_for=MODEL_FOR, aliases=ALIASES, progress=True,
                             log=lambda m, n=cfg.name, v=v: log(f"{n} v{v}: {m}"))
            entry[f"v{v}"] = summarize(stats)
            log(f"{cfg.name} v{v}: {entry[f'v{v}']['recommendation']['text']}")
        doc["scenarios"][cfg.name] = entry
        (out / "suite.json").write_text(json.dumps(doc, indent=2) + "\n")  # progress on disk
    doc["elapsed_s"] = round(time.perf_counter() - t0, 1)
    (out / "suite.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


def format_suite(doc: dict) -> str:
    """One table: per scenario and variant, each policy's exec time per task [s], its ratio
    to random and to reactive, and its share of the oracle's gain; then the recommendations."""
    pols = doc["policies"]
    w = max(len(p) for p in pols) + 2
    lines = [f"scenario suite: {doc['minutes']:g} min of data per cell, {doc['runs']} runs x "
             "the cell's tasks per policy, seed " f"{doc['seed']}",
             "per policy: exec time per task [s] / x random / x reactive / share of the "
             "oracle's gain over random", ""]
    head = f"{'scenario':<18}{'v':>2}  " + "".join(f"{p:>{max(w, 24)}}" for p in pols)
    lines += [head, "-" * len(head)]
    for name, e in doc["scenarios"].items():
        for v in doc["variants"]:
            s = e.get(f"v{v}")
            if s is None:
                continue
            row = f"{name:<18}{v:>2}  "
            for p in pols:
                f = s["policies"].get(p)
                if f is None:
                    row += f"{'-':>{max(w, 24)}}"
                    continue
                sh = f["oracle_gain_share"]
                cell = (f"{f['exec_time_s']:.1f}/{f['vs_random']:.2f}/{f['vs_reactive']:.2f}/"
                        f"{'-' if sh is None else f'{sh * 100:.0f}%'}")
                row += f"{cell:>{max(w, 24)}}"
            lines.append(row)
    lines.append("")
    for name, e in doc["scenarios"].items():
        for v in doc["variants"]:
            s = e.get(f"v{v}")
            if s is not None:
                lines.append(f"{name} v{v}: {s['recommendation']['text']}")
    return "\n".join(lines)
