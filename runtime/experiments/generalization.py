"""Does the learning win on cells nobody tuned it for? The scenario suite's protocol on generated
cells (runtime/cellgen), with the figures of `bench/generalization.py`.

Per cell (``gen:<seed>``): a random-policy collection (``minutes`` of cell time, every decision
recorded with its probability), the cell's model chosen from that data alone
(runtime/learning/choice.py: the cells have no ``[learning]`` table), and every policy against the
same seeded operator runs in each variant (runtime/experiments/suite.py, one sweep). Then, per
variant:

- the best heuristic: the fastest of random, round-robin, reactive and nearest-reactive;
- the learned policy, fixed before anything is measured: :data:`LEARNED` (greedy in variant 1,
  the lookahead planner in variant 2), against the best heuristic by the paired per-run
  difference: "beats" when faster by more than 2 standard errors, "worse" when slower by more;
- headroom: the oracle at least :data:`HEADROOM` faster than the best heuristic (where there is
  little to gain, no policy can show a gain);
- the learned policy's share of the oracle's gain over random.

And the off-policy check (variant 1, the collection's own): each of the heuristics and greedy
estimated from a second random collection alone (runtime/ope.py, doubly robust; not the one
greedy's model learned from, on which it would look better than it is), against its simulated exec
time per task: the absolute error in percent, and whether the log recommends what the simulator
recommends (greedy where it beats the best heuristic by more than 2 standard errors, else that
heuristic; the same rule both ways).

The seeds: settings are chosen on the tuning range (runtime.cellgen.TUNING_SEEDS); the held-out
range (HELDOUT_SEEDS) is run only to report.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: the learned policy per variant, fixed a priori (variant 2 plans over the shrinking box set)
LEARNED = {1: "greedy", 2: "monte-carlo-ops"}
HEURISTIC_POLICIES = ("random", "round-robin", "reactive", "nearest-reactive")
POLICIES = HEURISTIC_POLICIES + ("greedy", "monte-carlo-ops", "oracle")
#: the oracle this much faster than the best heuristic: a cell with something to gain
HEADROOM = 0.08
#: what the off-policy check estimates from the collection
OPE_POLICIES = HEURISTIC_POLICIES + ("greedy",)


def cell_figures(entry: dict, variant: int) -> dict:
    """One cell's figures in one variant, from its suite entry
    (runtime.experiments.suite.summarize)."""
    s = entry[f"v{variant}"]
    pol = s["policies"]
    learned = LEARNED[variant]
    bh = min((p for p in HEURISTIC_POLICIES if p in pol), key=lambda p: pol[p]["exec_time_s"])
    lt, ht = pol[learned]["exec_time_s"], pol[bh]["exec_time_s"]
    d = pol[learned].get("vs_best_heuristic_s", 0.0)
    se = pol[learned].get("vs_best_heuristic_se_s", 0.0)
    o = pol.get("oracle", {}).get("exec_time_s")
    verdict = "beats" if d < -2 * se else "worse" if d > 2 * se else "tie"
    return {"learned": learned, "learned_s": lt, "best_heuristic": bh, "best_heuristic_s": ht,
            "learned_vs_best_heuristic": round(lt / ht, 4), "diff_s": d, "diff_se_s": se,
            "verdict": verdict, "oracle_s": o,
            "headroom": bool(o is not None and o <= (1 - HEADROOM) * ht),
            "oracle_gain_share": pol[learned]["oracle_gain_share"]}


def ope_check(data: Path, model_dir: Path, sim: dict, minutes: float,
              log: Callable[[str], None]) -> dict:
    """Off-policy estimates against the simulator's variant-1 figures ``sim`` (the suite
    entry's v1 policies), from a second random collection of ``minutes`` (data seed 1, into
    ``data``): greedy's model was trained on the first, and a model judged on its own training
    log looks better than it is (runtime/ope.py)."""
    from runtime.dataset import dataset_cell
    from runtime.jobs import ensure_dataset
    from runtime.learning.model import SlowdownModel
    from runtime.ope import compare, estimate, load_decisions, recommend

    cfg = dataset_cell(model_dir.parent / "data")
    ensure_dataset(cfg, data, minutes, seed=1)
    model = SlowdownModel.load(model_dir, cfg)
    dec = load_decisions(data)
    res = {p: estimate(dec, p, model=model, cfg=cfg) for p in OPE_POLICIES}
    err = {p: round(100 * abs(r.exec_time_s - sim[p]["exec_time_s"]) / sim[p]["exec_time_s"], 3)
           for p, r in res.items()}
    rec = recommend(res)
    rec_log = rec["best"]
    # the simulator's recommendation by the same rule: greedy where it beats the best heuristic
    # by more than 2 standard errors of the paired per-run difference
    bh = sim_best_heuristic(sim)
    g = sim["greedy"]
    rec_sim = "greedy" if g["vs_best_heuristic_s"] < -2 * g["vs_best_heuristic_se_s"] else bh
    d_log, se_log = compare(res["greedy"], res[bh])
    est = ", ".join(f"{p} {r.exec_time_s:.2f} s" for p, r in res.items())
    log(f"{cfg.name}: off-policy estimates {est}"
        f" (errors {', '.join(f'{v:.1f}' for v in err.values())} %); recommends {rec_log}, "
        f"the simulator {rec_sim}")
    return {"decisions": len(dec),
            "estimates_s": {p: round(r.exec_time_s, 4) for p, r in res.items()},
            "ci_s": {p: [round(v, 4) for v in r.ci_s] for p, r in res.items()},
            "simulated_s": {p: sim[p]["exec_time_s"] for p in OPE_POLICIES},
            "abs_error_pct": err, "recommendation": rec_log, "simulator_recommendation": rec_sim,
            "greedy_vs_best_heuristic_log_s": [round(d_log, 4), round(se_log, 4)],
            # the log's point estimates order greedy and the simulator's best heuristic as
            # the simulator does (whatever the 2-standard-error rule then keeps)
            "same_order": bool((d_log < 0) == (g["vs_best_heuristic_s"] < 0)),
            "more_data_factor": rec["more_data_factor"],
            "same_recommendation": rec_log == rec_sim}


def sim_best_heuristic(sim: dict) -> str:
    return min((p for p in HEURISTIC_POLICIES if p in sim), key=lambda p: sim[p]["exec_time_s"])


def aggregate(per_cell: dict, variants: tuple[int, ...]) -> dict:
    """The benchmark's figures over the cells (module doc)."""
    doc: dict = {"cells": len(per_cell)}
    for v in variants:
        f = [c[f"v{v}"] for c in per_cell.values() if f"v{v}" in c]
        if not f:
            continue
        head = [x for x in f if x["headroom"]]
        shares = [x["oracle_gain_share"] for x in f if x["oracle_gain_share"] is not None]
        doc[f"v{v}"] = {
            "learned": LEARNED[v],
            "learned_vs_best_heuristic_mean": round(float(np.mean(
                [x["learned_vs_best_heuristic"] for x in f])), 4),
            "cells_with_headroom": len(head),
            "learned_beats_best_heuristic_frac": (round(sum(x["verdict"] == "beats"
                                                            for x in head) / len(head), 4)
                                                  if head else None),
            "learned_worse_than_best_heuristic": sum(x["verdict"] == "worse" for x in f),
            "oracle_gain_share_mean": round(float(np.mean(shares)), 4) if shares else None,
        }
    o = [c["ope"] for c in per_cell.values() if "ope" in c]
    if o:
        doc["ope"] = {"abs_error_pct_mean": round(float(np.mean(
            [e for c in o for e in c["abs_error_pct"].values()])), 3),
            "same_recommendation_frac": round(sum(c["same_recommendation"] for c in o)
                                              / len(o), 4),
            "same_order_frac": round(sum(c.get("same_order", False) for c in o) / len(o), 4)}
    return doc


def run_generalization(seeds: list[int], out: Path, minutes: float = 180.0, runs: int = 20,
                       seed: int = 1000, variants: tuple[int, ...] = (1, 2),
                       tasks: int | None = None, mc_budget_s: float = 0.05,
                       workers: int | None = None, max_epochs: int | None = None,
                       cluster: str = "local", ope: bool = True,
                       log: Callable[[str], None] = print) -> dict:
    """The suite's protocol on the generated cells of ``seeds`` (module doc); returns the
    benchmark's JSON document, also written to ``out/generalization.json``."""
    from runtime.experiments.suite import run_suite

    t0 = time.perf_counter()
    names = [f"gen:{s}" for s in seeds]
    suite = run_suite(out, names, minutes, runs, seed, variants, tasks, 0, mc_budget_s,
                      workers, POLICIES, max_epochs, log=log, cluster=cluster)
    per_cell: dict = {}
    for name, entry in suite["scenarios"].items():
        c = {v_key: cell_figures(entry, v) for v in variants
             if (v_key := f"v{v}") in entry}
        if ope and 1 in variants:
            try:
                c["ope"] = ope_check(out / name / "data-ope", out / name / "model",
                                     entry["v1"]["policies"], minutes, log)
            except ValueError as e:  # no overlap, no records: said, not hidden
                c["ope_error"] = str(e)
                log(f"{name}: off-policy check failed: {e}")
        c["model_choice"] = _choice_of(out / name / "model")
        per_cell[name] = c
    doc = aggregate(per_cell, variants)
    doc.update({"seeds": list(seeds), "minutes": minutes, "runs": runs, "seed": seed,
                "per_cell": per_cell, "elapsed_s": round(time.perf_counter() - t0, 1)})
    (out / "generalization.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


def _choice_of(model_dir: Path) -> str | None:
    try:
        meta = json.loads((model_dir / "model.json").read_text())
    except (OSError, ValueError):
        return None
    ch = meta.get("choice")
    return ch["chosen"] if ch else f"{meta.get('feature_set')}/{meta.get('target')} (fixed)"
