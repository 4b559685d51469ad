"""The cell that keeps learning, measured (runtime/experiments/adaptation.py, `hrc-cell
adapt`): per change of the cell, how long the adapting cell takes to recover and what the
change costs it against a frozen model; and, on a shift without change, its false drift
alarms and swaps.

    .venv/bin/python bench/adaptation.py [--scenario paper-real] [--quick]
        [--kinds thresholds,areas,box,habits] [--seed 1] [--model DIR] [--out DIR] [--smoke]
        [--cluster local|auto|ray://HOST:PORT] [--shared-dir DIR] [--workers N]

Without ``--model`` it collects 240 min of the scenario's data (seed 7) and trains the model the
cell starts with (cached under ``--out``). Each change: a shift of 150 cell minutes changed at
minute 60, run frozen, adapting and oracle on the same operator (the frozen and oracle runs are
reused from ``--out`` when the same shift was run there before); then a 240 min shift without
change, adapting. ``--quick``: change at 30 of 90 min, 120 min of data, 60 min without change
(a short run, not the targets' figures); ``--smoke`` (tests/bench: the code path, not the
figures): change at 4 of 10 min, 10 min of data, 3 epochs, the thresholds change only, a
retraining every 5 min (so that one runs: registry, retraining process, validation), 4 min
without change. The adapting cell runs the station's defaults
(no exploration: exploring 0.2 of the decisions for 30 min after a drift alarm cost more than
its data brought, README) and holds out at most 5 min (``holdout_max_min``). Each change also
runs greedy swapped at the change to a model trained on as much data of the changed cell as
the initial model had (the "retrained offline" reference: what a full retraining gets).
Each shift (a change, and the shift without change) is a task of one sweep (runtime/sweep.py),
after the initial model's: ``--cluster`` spreads them over a Ray cluster (``--shared-dir``: the
initial model there, where every node sees it; each shift's runs under ``--out``, which must be
shared too); locally they run one after the other unless ``--workers``. The adapting cell's
figures depend on the time its retrainings take (they pass as cell time): by default
(``--retrain-time 10``) each retraining costs a fixed 10 cell seconds, what these retrainings
take in CPU time (6-11 s each for a fine-tuning, 3-4 s for the untrained candidate; measured
2026-12-22), so that a run's figures are the same on a loaded machine as on an idle one: two
runs of the same shift beside different load gave identical figures. ``--retrain-time cpu``:
each retraining's own CPU time (its process and children), which does not grow with the load
either, but moves by some percent with it (caches, clock), and a candidate that arrives a task
later changes the rest of the shift: one seed's areas penalty was 12.8 and 3.1 % in two runs
(a late bad swap in one); ``wall``: the wall time (before 2026-12-22: under load a retraining
then took longer in cell time, one shift's figures moved by +-2-5 points between runs).
Progress on stderr; the last line of stdout:

{"changes": {KIND: {"recovery_min", "frozen_penalty_pct", "adapted_penalty_pct",
 "frozen_excess_pct", "adapted_excess_pct", ...}}, "false_swaps": N, "false_alarms": N, ...}

``*_penalty_pct``: execution time per task over the hour after the change against the
oracle's, in percent; ``*_excess_pct``: the same minus the run's own pre-change penalty (what
the change costs); with ``--informed K``, ``informed_penalty_pct`` (the oracle that knows the
changed cell but not the operator's future, against the oracle that sees it: what no
retraining can remove) and ``*_vs_informed_pct`` (the penalties against it). Targets (issue
17): recovery under 30 cell minutes for every kind, adapted penalty at most half the frozen
one, 0 swaps and 0 alarms on the shift without change; issue 31 (with ``--informed``): the
adapting cell within 2 points of the reference against the informed oracle
(``adapted_vs_informed_pct <= reference_vs_informed_pct + 2``) per kind, recovery under 30
min for the areas and habits changes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.experiments.adaptation import CHANGES, adapt, initial_model  # noqa: E402
from runtime.learning.settings import LearningSettings  # noqa: E402
from runtime.sweep import Task, add_cluster_arguments, run_tasks, task_log  # noqa: E402

BENCH_LEARNING = replace(LearningSettings(), holdout_max_min=5.0)
SMOKE_KEYS = ("changes", "false_swaps", "false_alarms", "targets", "change_at_min", "shift_min",
              "no_change_min", "total_s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper-real")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--kinds", default=",".join(CHANGES))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--model", help="the model the cell starts with (default: trained here)")
    ap.add_argument("--out", default="out/bench-adaptation")
    ap.add_argument("--no-change-min", type=float, help="minutes of the shift without change "
                    "(default 240, quick 60)")
    ap.add_argument("--informed", type=int, default=0, metavar="K",
                    help="also run the informed oracle with K futures per box (knows the "
                    "changed cell, not the future: the floor of any retraining; K = 8: ~4 min "
                    "per change beside three more seeds; default 0: not run)")
    ap.add_argument("--smoke", action="store_true", help="change at 4 of 10 min, 10 min of "
                    "data, 3 epochs, thresholds only, 4 min without change")
    ap.add_argument("--retrain-time", default="10", help="what a retraining costs in cell "
                    "time: a number of cell seconds (default 10: these retrainings' CPU time; "
                    "reproducible on any load), cpu (its process's CPU time) or wall (its wall "
                    "time) (runtime/experiments/adaptation.py RetrainClock)")
    ap.add_argument("--no-areas-check", action="store_true", help="without the model check's "
                    "areas check (runtime/learning/areacheck.py; the defaults before "
                    "2026-12-22, with --set regoal_first=false)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a learning setting of the adapting cell (runtime/learning/"
                    "settings.py), e.g. followup_min=2.5; repeatable")
    add_cluster_arguments(ap)
    ap.add_argument("--workers", type=int, default=1, help="with --cluster local: shifts at "
                    "once (default 1, one after the other, as the README's figures were "
                    "measured: the adapting cell's retrainings run in real time, so shifts side "
                    "by side on the same cores change its figures)")
    args = ap.parse_args()
    cfg = load_scenario(args.scenario)
    learning = BENCH_LEARNING
    for kv in args.set:
        learning = _set(learning, kv)
    if args.smoke:
        cfg = replace(cfg, learning=replace(cfg.learning, max_epochs=3))
        args.kinds, args.no_change_min = "thresholds", args.no_change_min or 4.0
        learning = replace(learning, schedule_min=5.0)
    out = Path(args.out) / cfg.name
    t0 = time.perf_counter()

    def log(m: str) -> None:
        print(f"[{time.perf_counter() - t0:7.0f} s] {m}", file=sys.stderr, flush=True)

    at, minutes, data_min = ((4.0, 10.0, 10.0) if args.smoke else (30.0, 90.0, 120.0)
                             if args.quick else (60.0, 150.0, 240.0))
    quiet_min = args.no_change_min or (60.0 if args.quick else 240.0)
    kinds = [k for k in args.kinds.split(",") if k]
    # the shifts are tasks of one sweep (runtime/sweep.py), after the initial model's
    shared = Path(args.shared_dir) if args.shared_dir else out
    tasks, after = [], ()
    if args.model:
        model = Path(args.model)
    else:
        init = shared / f"initial-{data_min:g}"
        model = init / "model"
        tasks.append(Task(f"{cfg.name}/initial-model", initial_model, (cfg, init, data_min),
                          {"log": task_log}))
        after = (tasks[-1].key,)
    shift = {"model_dir": model, "seed": args.seed, "learning": learning, "log": task_log,
             "retrain_time": args.retrain_time, "areas_check": not args.no_areas_check}
    for kind in kinds:
        tasks.append(Task(f"{cfg.name}/shift/{kind}", adapt, (cfg, kind, at, minutes, out),
                          {**shift, "reference_minutes": data_min,
                           "informed_futures": args.informed}, after=after,
                          inputs=(str(model / "model.json"),)))
    tasks.append(Task(f"{cfg.name}/shift/none", adapt, (cfg, "none", 0.0, quiet_min, out),
                      shift, after=after, inputs=(str(model / "model.json"),)))
    log(f"{len(kinds)} changes ({minutes:g} min, changed at {at:g}) and {quiet_min:g} min "
        f"without change, on {args.cluster}")
    docs = run_tasks(tasks, cluster=args.cluster, workers=args.workers, label="adaptation",
                     shared_dir=shared, log=log)
    changes = {}
    for kind in kinds:
        doc = docs[f"{cfg.name}/shift/{kind}"]
        s = doc["summary"]
        a = doc["arms"]["adapting"]
        changes[kind] = {
            "recovery_min": s["recovery_min"],
            "frozen_penalty_pct": s["frozen_penalty_pct"],
            "adapted_penalty_pct": s["adapted_penalty_pct"],
            "frozen_excess_pct": s["frozen_excess_pct"],
            "adapted_excess_pct": s["adapted_excess_pct"],
            "pre_change_penalty_pct": round(100 * (s["adapting"]["pre_ratio_to_oracle"] - 1), 2),
            # greedy with a model trained offline on data of the changed cell: the floor
            "retrained_offline_penalty_pct": s.get("reference_penalty_pct"),
            "retrained_offline_excess_pct": s.get("reference_excess_pct"),
            # with --informed: the informed oracle (knows the cell, not the future) against
            # the oracle, and the others against it
            **{k: s[k] for k in ("informed_penalty_pct", "frozen_vs_informed_pct",
                                 "adapted_vs_informed_pct", "reference_vs_informed_pct")
               if k in s},
            "drift_alarms_min": a["drift_alarms_min"],
            "drift_alarms_by": a.get("drift_alarms_by", []), "swaps_min": a["swaps_min"],
            # the learner's history also holds its other decisions (a trial's rollback, a
            # model staged from the registry): the retrainings are the jobs
            "retrains": len(jobs := [r for r in a["retrains"]
                                     if r["verdict"] in ("promoted", "rejected", "failed")]),
            "retrain_wall_s": [r["wall_s"] for r in jobs],
            "retrain_cpu_s": [r.get("cpu_s") for r in jobs],
            "trials": {v: sum(1 for r in a["retrains"] if (r.get("trial") or {}).get(
                "verdict") == v) for v in ("passed", "failed")},
            "explored_decisions": a["explored_decisions"],
        }
        log(f"change {kind}: {json.dumps(changes[kind])}")
    quiet = docs[f"{cfg.name}/shift/none"]
    rec = [v["recovery_min"] for v in changes.values()]
    print(json.dumps({
        "scenario": cfg.name, "quick": args.quick, "seed": args.seed,
        "retrain_time": args.retrain_time, "areas_check": not args.no_areas_check,
        "learning_set": args.set,
        "change_at_min": at, "shift_min": minutes, "no_change_min": quiet_min,
        "changes": changes,
        "false_swaps": quiet["false_swaps"], "false_alarms": quiet["false_alarms"],
        "targets": {
            "recovery_under_30_min": all(r is not None and r < 30 for r in rec),
            "adapted_at_most_half_frozen": all(
                v["adapted_penalty_pct"] <= 0.5 * v["frozen_penalty_pct"]
                for v in changes.values()),
            "adapted_excess_at_most_half_frozen": all(
                v["adapted_excess_pct"] <= 0.5 * v["frozen_excess_pct"]
                for v in changes.values()),
            "no_false_swaps_or_alarms": quiet["false_swaps"] == 0 and quiet["false_alarms"] == 0,
            **({"adapted_within_2_of_reference_vs_informed": {
                k: v["adapted_vs_informed_pct"] <= v["reference_vs_informed_pct"] + 2.0
                for k, v in changes.items()},
                "recovery_under_30_min_areas_habits": all(
                    changes[k]["recovery_min"] is not None and changes[k]["recovery_min"] < 30
                    for k in ("areas", "habits") if k in changes)} if args.informed else {}),
            **({"adapted_at_most_half_frozen_vs_informed": all(
                v["adapted_vs_informed_pct"] <= 0.5 * v["frozen_vs_informed_pct"]
                for v in changes.values())} if args.informed else {}),
        },
        "cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2),
        "total_s": round(time.perf_counter() - t0, 1),
    }))


def _set(learning: LearningSettings, kv: str) -> LearningSettings:
    """``KEY=VALUE`` into the settings, VALUE of the field's type."""
    key, sep, value = kv.partition("=")
    fields = {f.name: f for f in dataclasses.fields(LearningSettings)}
    if not sep or key not in fields:
        raise SystemExit(f"--set {kv}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
    old = getattr(learning, key)
    if isinstance(old, bool):
        if value not in ("true", "false"):
            raise SystemExit(f"--set {kv}: expected true or false")
        new = value == "true"
    elif isinstance(old, (int, float, str)):
        try:
            new = type(old)(value)
        except ValueError:
            raise SystemExit(f"--set {kv}: expected a {type(old).__name__}") from None
    else:
        raise SystemExit(f"--set {kv}: {key} cannot be set here")
    return replace(learning, **{key: new})


if __name__ == "__main__":
    main()
