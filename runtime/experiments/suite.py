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
policy and the recommendation (:func:`runtime.experiments.evaluation.recommend`), which says
plainly when a heuristic is as good.

Data sets and models are kept under the output directory and reused (``runtime.jobs``), so a
second call only evaluates.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from runtime.config import load_scenario
from runtime.jobs import CELL_MODEL, PAPER_MODEL, ensure_dataset, model_task

#: the packaged cells of the suite (README, "Scenarios", says how they differ)
SUITE = ("paper-real", "paper-real-calm", "cyclic-line", "crossing")
POLICIES = ("random", "round-robin", "reactive", "nearest-reactive", "greedy-paper", "greedy",
            "monte-carlo-ops", "oracle")
LEARNED = ("greedy-paper", "greedy", "monte-carlo-fresh", "monte-carlo-ops")
ALIASES = {"greedy-paper": "greedy"}
MODEL_FOR = {"greedy-paper": "paper", "greedy": "main", "monte-carlo-fresh": "main",
             "monte-carlo-ops": "main"}


def summarize(stats: dict) -> dict:
    """The figures of one scenario and variant from its PolicyStats."""
    from runtime.experiments.evaluation import compare, recommend
    from runtime.recommend import EVALUATION_ONLY, HEURISTICS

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
    # each policy against the fastest heuristic: the paired difference over the runs [s] (the
    # same operator in every policy's run k) and its standard error
    heur = {k: e for k, e in t.items() if k in HEURISTICS}
    bh = min(heur, key=heur.get) if heur else None
    for k in pol:
        if bh is not None and k != bh:
            d, se = compare(stats, k, bh)
            pol[k]["vs_best_heuristic_s"] = round(d, 4)
            pol[k]["vs_best_heuristic_se_s"] = round(se, 4)
    return {"best_heuristic": bh,
            "oracle_vs_best_heuristic": (round(o / heur[bh], 4)
                                         if o is not None and bh is not None else None),
            "best_learned": best, "learned_vs_reactive": round(learned[best] / re_, 4),
            "learned_vs_random": round(learned[best] / r, 4),
            "oracle_gain_share": share(learned[best]),
            "reactive_vs_random": round(re_ / r, 4), "policies": pol,
            "recommendation": recommend(stats)}


def suite_tasks(cfgs: list, shared: Path, minutes: float, runs: int, seed: int,
                variants: tuple[int, ...], tasks: int | None, data_seed: int,
                mc_budget_s: float, policies: tuple[str, ...]) -> list:
    """The suite as units of work (runtime/sweep.py): per cell its collection (unless its
    data set is there), its two models after it, and per variant and policy batches of
    evaluation runs after the model they use; data sets and models under ``shared``."""
    from runtime.experiments.evaluation import evaluation_tasks
    from runtime.sweep import Task

    out = []
    for cfg in cfgs:
        base = shared / cfg.name
        data = base / "data"
        after: tuple[str, ...] = ()
        if not (data / "samples.csv").exists():
            out.append(Task(f"{cfg.name}/collect", ensure_dataset,
                            (cfg, data, minutes, data_seed)))
            after = (out[-1].key,)
        trained = {}
        specs = (("main", CELL_MODEL),) + ((("paper", PAPER_MODEL),) if any(
            MODEL_FOR.get(p) == "paper" for p in policies) else ())
        for key, spec in specs:
            out.append(Task(f"{cfg.name}/train/{spec.name}", model_task,
                            (cfg, data, base, spec), after=after,
                            inputs=(str(data / "samples.csv"),)))
            trained[key] = (out[-1].key,)
        models = {k: str(base / spec.name) for k, spec in specs}
        for v in variants:
            out += evaluation_tasks(cfg.with_variant(v), list(policies), models, runs=runs,
                                    seed=seed, tasks_per_run=tasks, mc_budget_s=mc_budget_s,
                                    model_for=MODEL_FOR, aliases=ALIASES,
                                    prefix=f"{cfg.name}/v{v}", after=trained)
    return out


def run_suite(out: Path, scenarios: list[str] | None = None, minutes: float = 180.0,
              runs: int = 20, seed: int = 1000, variants: tuple[int, ...] = (1, 2),
              tasks: int | None = None, data_seed: int = 0, mc_budget_s: float = 0.05,
              workers: int | None = None, policies: tuple[str, ...] = POLICIES,
              max_epochs: int | None = None,
              log: Callable[[str], None] = print, cluster: str = "local",
              shared_dir: Path | None = None) -> dict:
    """Collect, train and evaluate each scenario (see the module); returns the JSON document,
    also written to ``out/suite.json``. ``max_epochs`` caps the trainings (a quick look; the
    scenarios' own ``learning.max_epochs`` otherwise). Every collection, training and batch
    of evaluation runs is a task of one sweep (runtime/sweep.py) on ``cluster`` ("local": up
    to ``workers`` processes of this PC; or a Ray cluster), the cells side by side; data sets
    and models under ``shared_dir`` (default ``out``: on a cluster, a directory every node
    sees at the same path). Where each task ran and how long it took: ``out/suite-tasks.json``.
    """
    from dataclasses import replace

    from runtime.experiments.evaluation import evaluation_stats
    from runtime.sweep import check_cluster, run_tasks

    check_cluster(cluster)
    t0 = time.perf_counter()
    names = list(scenarios or SUITE)
    cfgs = [load_scenario(n) for n in names]  # a bad name fails before any work
    if max_epochs is not None:
        cfgs = [replace(c, learning=replace(c.learning, max_epochs=max_epochs)) for c in cfgs]
    out.mkdir(parents=True, exist_ok=True)
    shared = Path(shared_dir) if shared_dir is not None else out
    doc: dict = {"scenarios": {}, "minutes": minutes, "runs": runs, "seed": seed,
                 "data_seed": data_seed, "variants": list(variants), "policies": list(policies)}
    ts = suite_tasks(cfgs, shared, minutes, runs, seed, variants, tasks, data_seed, mc_budget_s,
                     policies)
    for i, cfg in enumerate(cfgs):
        log(f"suite [{i + 1}/{len(cfgs)}] {cfg.name}: {cfg.description}")
    log(f"suite: {len(ts)} tasks on {cluster}")
    left = {}
    for t in ts:
        left[t.key.rsplit("/evaluate/", 1)[0]] = left.get(t.key.rsplit("/evaluate/", 1)[0],
                                                          0) + 1
    got: dict[str, list] = {}

    def done(key: str, result) -> None:
        group = key.rsplit("/evaluate/", 1)[0]
        if "/evaluate/" not in key:
            log(f"{key}: done ({result})")
            return
        got.setdefault(group, []).append(result)
        left[group] -= 1
        if left[group] == 0:
            name, v = group.rsplit("/v", 1)
            rec = summarize(evaluation_stats(list(policies), got[group]))["recommendation"]
            log(f"{name} v{v}: {rec['text']}")

    res = run_tasks(ts, cluster=cluster, workers=workers, label="suite", shared_dir=shared,
                    on_done=done, log=log)
    for cfg in cfgs:
        entry = {"description": cfg.description, "source": cfg.source,
                 "features": cfg.learning.features, "target": cfg.learning.target}
        for v in variants:
            prefix = f"{cfg.name}/v{v}/evaluate/"
            stats = evaluation_stats(list(policies),
                                     [r for k, r in res.items() if k.startswith(prefix)])
            entry[f"v{v}"] = summarize(stats)
        doc["scenarios"][cfg.name] = entry
    doc["elapsed_s"] = round(time.perf_counter() - t0, 1)
    (out / "suite.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "suite-tasks.json").write_text(json.dumps(res.to_json(), indent=2) + "\n")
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
