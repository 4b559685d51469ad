"""Sub-commands of continuous learning: `hrc-cell models ...` (the model registry) and
`hrc-cell adapt` (the adaptation experiment).

    hrc-cell models add --registry DIR MODEL_DIR [--scenario NAME] [--no-promote]
    hrc-cell models list --registry DIR [--json]
    hrc-cell models show --registry DIR ID
    hrc-cell models promote --registry DIR ID [--trial]
    hrc-cell models rollback --registry DIR
    hrc-cell models retrain --registry DIR [--data DIR --scenario NAME]
    hrc-cell models check MODEL_DIR --data DIR [DIR ...] [--station FILE] [--out DIR]

``promote`` and ``rollback`` change which model the registry says is current; a cell running
with that registry swaps it in at its next task boundary (``--trial``: and rolls it back when
over its first place motions it fits the cell clearly worse than the model it replaced, as
the cell's own retrained models are; runtime/learning/trial.py). ``retrain`` without ``--data`` asks
the cell running with the registry for a retraining (as its web page's button does); with
``--data`` it runs one here, on that dataset as the recent data, validated against the
current model, and promotes the candidate when it is better (runtime/learning/retrain.py).
``check`` replays recorded shifts through the model check at the station's limits and says how
close they came (runtime/learning/fitreplay.py): how an integrator sets the limits on a cell.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from runtime.cli.commands import POS_FLOAT, _user_errors


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("models", help="the model registry: list, show, promote, rollback, "
                       "add, retrain", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    msub = p.add_subparsers(dest="models_command", metavar="ACTION")
    msub.required = True

    def reg_arg(q):
        q.add_argument("--registry", required=True, help="the model registry's directory")

    q = msub.add_parser("list", help="every model: status, parent, reason, held-out figures")
    reg_arg(q)
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_list)
    q = msub.add_parser("show", help="one model's lineage, validation and history")
    reg_arg(q)
    q.add_argument("id")
    q.set_defaults(func=cmd_show)
    q = msub.add_parser("promote", help="make a model the current one (a running cell swaps "
                        "it in at its next task boundary)")
    reg_arg(q)
    q.add_argument("id")
    q.add_argument("--why", default="", help="recorded in the registry's log")
    q.add_argument("--trial", action="store_true",
                   help="on trial: a running cell rolls it back when, over its first place "
                   "motions ([learning] trial_places), it fits the cell clearly worse than the "
                   "model it replaced")
    q.set_defaults(func=cmd_promote)
    q = msub.add_parser("rollback", help="back to the model current before the current one")
    reg_arg(q)
    q.add_argument("--why", default="")
    q.set_defaults(func=cmd_rollback)
    q = msub.add_parser("add", help="copy a trained model into the registry (made current "
                        "when there is none); creates the registry if needed")
    reg_arg(q)
    q.add_argument("model", help="a model directory (hrc-cell train --out)")
    q.add_argument("--scenario", help="the cell (default: the cell of the data set the "
                   "model was trained on, as `train` finds it; else its packaged scenario)")
    q.add_argument("--no-promote", action="store_true")
    q.set_defaults(func=cmd_add)
    q = msub.add_parser("retrain", help="ask the running cell for a retraining, or run one "
                        "here with --data")
    reg_arg(q)
    q.add_argument("--data", help="run it here: the dataset to take the recent data from")
    q.add_argument("--scenario", help="with --data: the cell file (default: the current "
                   "model's cell, as `models add` finds it)")
    q.add_argument("--recent-min", type=POS_FLOAT, default=30.0, help="the recent window, "
                   "held-out part included (runtime/learning/settings.py)")
    q.add_argument("--older-share", type=float, default=0.5)
    q.add_argument("--margin", type=float, default=0.1)
    q.add_argument("--seed", type=int, default=0)
    q.set_defaults(func=cmd_retrain)

    q = msub.add_parser("check", help="replay recorded shifts through the model check: "
                        "the highest windows, the alarms, the headroom to its limits")
    q.add_argument("model", nargs="?", help="a model directory; with --registry a model id "
                   "(default: the registry's current model)")
    q.add_argument("--registry", help="take the model from this registry")
    q.add_argument("--data", nargs="+", required=True, help="datasets (hrc-cell run's or "
                   "collect's), replayed one after the other")
    q.add_argument("--station", help="the station file whose [controller] model_check_* "
                   "limits to use (default: the defaults)")
    q.add_argument("--scenario", help="the cell (default: the first dataset's)")
    q.add_argument("--out", help="write check.json and check.png (both checks over time) here")
    q.set_defaults(func=cmd_check)

    p = sub.add_parser("adapt", help="the adaptation experiment: the cell changes mid-shift; "
                       "frozen model, adapting cell and oracle on the same operator")
    p.add_argument("--scenario", default="paper-real")
    p.add_argument("--change", required=True, help="thresholds, areas, box, habits, or none "
                   "(no change: false alarms and swaps)")
    p.add_argument("--change-at-min", type=POS_FLOAT, default=60.0)
    p.add_argument("--minutes", type=POS_FLOAT, default=150.0, help="cell minutes of the shift")
    p.add_argument("--seed", type=int, default=1, help="seed of the simulated cell (operator)")
    p.add_argument("--model", help="the model the cell starts with (default: collect "
                   "--data-minutes and train one into OUT/initial)")
    p.add_argument("--data-minutes", type=POS_FLOAT, default=240.0)
    p.add_argument("--rolling-min", type=POS_FLOAT, default=10.0)
    p.add_argument("--explore", type=float, default=0.0, help="the adapting cell's exploration "
                   "share epsilon (default 0: off)")
    p.add_argument("--explore-drift", type=float, default=0.0, help="the adapting cell's "
                   "exploration share after a drift alarm (default 0: off)")
    p.add_argument("--explore-max", type=float, default=0.1, help="at most this share of any "
                   "50 consecutive decisions explored")
    p.add_argument("--reference-min", type=POS_FLOAT, help="also run greedy swapped at the "
                   "change to a model trained on this many minutes of data of the changed cell "
                   "(what a full retraining gets)")
    p.add_argument("--informed", type=int, default=0, metavar="K",
                   help="also run the informed oracle: each box tried on K forks of the world "
                   "with new futures of the operator, the mean taken (knows the cell, not the "
                   "future: the floor of any scheduler that cannot see the future; default 0: "
                   "not run)")
    p.add_argument("--out", default="out/adapt")
    p.set_defaults(func=cmd_adapt)


def _registry(path: str):
    from runtime.learning.registry import Registry

    return Registry(path)


def _fmt(v, spec: str = ".4g") -> str:
    return "-" if v is None else format(v, spec)


@_user_errors("models list")
def cmd_list(args) -> int:
    reg = _registry(args.registry)
    rows = reg.entries()
    if args.json:
        print(json.dumps([r.to_json() for r in rows], indent=2))
        return 0
    print(f"registry {reg.root} (cell {reg.cell}): {len(rows)} models, current "
          f"{reg.current() or '-'}")
    print(f"{'id':<7} {'status':<12} {'parent':<7} {'reason':<9} {'created':<26} "
          f"{'test MSE':>9} {'held-out':>9} {'parent':>9} {'ratio':>6} {'ranking':>7}")
    for r in rows:
        v = r.validation or {}
        print(f"{r.id:<7} {r.status:<12} {r.parent or '-':<7} {r.reason:<9} {r.created:<26} "
              f"{_fmt(r.test_mse):>9} {_fmt(v.get('candidate_mse')):>9} "
              f"{_fmt(v.get('parent_mse')):>9} {_fmt(v.get('ratio'), '.2f'):>6} "
              f"{_fmt(v.get('ranking_ratio'), '.2f'):>7}")
    return 0


@_user_errors("models show")
def cmd_show(args) -> int:
    reg = _registry(args.registry)
    meta = reg.model_meta(args.id)
    status = next(e.status for e in reg.entries() if e.id == args.id)
    keep = ("scenario", "k", "hidden_layers", "horizon_s", "test_mse", "data", "train_s")
    print(json.dumps({"id": args.id, "status": status, "dir": str(reg.model_dir(args.id)),
                      **{k: meta.get(k) for k in keep}, "lineage": meta.get("lineage"),
                      "history": reg.history(args.id)}, indent=2))
    return 0


@_user_errors("models promote")
def cmd_promote(args) -> int:
    reg = _registry(args.registry)
    status = {e.id: e for e in reg.entries()}.get(args.id)
    reg.promote(args.id, by="operator (hrc-cell models promote)", why=args.why,
                trial=args.trial)
    if status is not None and status.status == "rejected":
        print(f"note: {args.id} was rejected by its validation ({status.validation})",
              file=sys.stderr)
    print(f"{args.id} is the current model of {reg.root} (a running cell swaps it in at its "
          "next task boundary" + (", on trial against the one it replaces" if args.trial
                                  else "") + ")")
    return 0


@_user_errors("models rollback")
def cmd_rollback(args) -> int:
    reg = _registry(args.registry)
    rec = reg.rollback(by="operator (hrc-cell models rollback)", why=args.why)
    print(f"rolled back from {rec['from']} to {rec['model']} (a running cell swaps it in at "
          "its next task boundary)")
    return 0


def _note(cmd: str):
    return lambda m: print(f"hrc-cell {cmd}: {m}", file=sys.stderr)


@_user_errors("models add")
def cmd_add(args) -> int:
    from runtime.cells import cell_of_model
    from runtime.learning.registry import Registry, read_model_meta

    read_model_meta(args.model)  # not a model directory: the registry's message
    cfg = cell_of_model(args.model, args.scenario, note=_note("models add"))
    reg = Registry.create(args.registry, cfg)
    mid = reg.add(args.model, cfg=cfg, by="operator (hrc-cell models add)")
    msg = f"added {args.model} as {mid}"
    with reg.locked():  # no current model checked and the promotion written: one step
        if not args.no_promote and reg.current() is None:
            reg.promote(mid, by="operator (hrc-cell models add)", why="the first model")
            msg += " (current)"
    print(msg)
    return 0


@_user_errors("models check")
def cmd_check(args) -> int:
    from runtime.cells import cell_of_dataset
    from runtime.controller.settings import load_station
    from runtime.learning.fitreplay import plot_png, replay_fit
    from runtime.learning.model import SlowdownModel

    if args.registry:
        reg = _registry(args.registry)
        mid = args.model or reg.current()
        if mid is None:
            raise ValueError(f"{reg.root}: no current model; name one")
        model_dir = reg.model_dir(mid)
    elif args.model:
        model_dir = Path(args.model)
    else:
        raise ValueError("name a model directory, or --registry DIR [ID]")
    cfg = cell_of_dataset(args.data[0], args.scenario, note=_note("models check"))
    model = SlowdownModel.load(model_dir, cfg)
    c = load_station(args.station, cfg).controller
    rep = replay_fit(model, args.data, cfg, window=c.model_check_window,
                     ratio=c.model_check_ratio, operations=c.model_check_operations,
                     operations_window=c.model_check_operations_window,
                     operations_limit=c.model_check_operations_limit)
    summary = {"model": str(model_dir), **rep.summary()}
    for line in summary["advice"]:
        print(line, file=sys.stderr)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "check.json").write_text(json.dumps(summary, indent=2) + "\n")
        plot_png(rep, out / "check.png")
        print(f"report: {out / 'check.json'}, {out / 'check.png'}", file=sys.stderr)
    print(json.dumps(summary))
    return 0


@_user_errors("models retrain")
def cmd_retrain(args) -> int:
    from dataclasses import replace

    from runtime.cells import cell_of_model
    from runtime.config import cell_origin
    from runtime.learning.learner import older_sources, settle_job, start_job
    from runtime.learning.settings import LearningSettings

    reg = _registry(args.registry)
    if args.data is None:
        reg.record("retrain_requested", by="operator (hrc-cell models retrain)")
        print(f"retraining requested in {reg.root}: a cell running with this registry starts "
              "it (see its web page or `hrc-cell models list`)")
        return 0
    cur = reg.current()
    if cur is None:
        print(f"hrc-cell models retrain: {reg.root}: no current model to validate against",
              file=sys.stderr)
        return 2
    # the current model's cell, found as `models add` finds it (a bad name fails here)
    cfg = cell_of_model(reg.model_dir(cur), args.scenario, note=_note("models retrain"))
    origin = cell_origin(cfg)
    scenario = cfg.name if origin is not None and origin["packaged"] else cfg.source
    job, spec = start_job(reg, scenario=scenario, parent=cur, reason="operator",
                          live=args.data, older=older_sources(reg, cur, Path(args.data)),
                          seed=args.seed, t_s=None, by="operator (hrc-cell models retrain)",
                          **replace(LearningSettings(), recent_min=args.recent_min,
                                    older_share=args.older_share,
                                    margin=args.margin).job_fields())
    print(f"retraining {spec.id} (process {job.pid}) ...", file=sys.stderr)
    last = None
    while job.poll() is None:
        p = job.progress()
        line = f"  {p.get('stage')}: {p.get('done', 0)}/{p.get('total', 0)} {p.get('unit', '')}"
        if line != last and sys.stderr.isatty():
            print(line, file=sys.stderr)
            last = line
        time.sleep(0.5)
    out = settle_job(reg, job, {"id": spec.id, "parent": cur, "reason": "operator",
                                "by": spec.by})
    print(json.dumps({"model": spec.id, "verdict": out["verdict"], "why": out["why"],
                      **{k: v for k, v in out["done"].items() if k != "validation"}}))
    return 0 if out["verdict"] != "failed" else 1


@_user_errors("adapt")
def cmd_adapt(args) -> int:
    from dataclasses import replace

    from runtime.config import load_scenario
    from runtime.experiments.adaptation import adapt, initial_model
    from runtime.learning.settings import LearningSettings

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    cfg = load_scenario(args.scenario)
    out = Path(args.out)
    model = Path(args.model) if args.model else initial_model(cfg, out / "initial",
                                                              args.data_minutes, log=log)
    learning = replace(LearningSettings(), explore_epsilon=args.explore,
                       explore_drift_epsilon=args.explore_drift,
                       explore_max_fraction=args.explore_max)
    doc = adapt(cfg, args.change, args.change_at_min, args.minutes, out, model_dir=model,
                seed=args.seed, rolling_min=args.rolling_min, learning=learning,
                reference_minutes=args.reference_min, informed_futures=args.informed, log=log)
    s = doc["summary"]
    brief = {k: v for k, v in s.items() if k != "series"}
    if args.change == "none":
        brief = {"false_alarms": doc["false_alarms"], "false_swaps": doc["false_swaps"]}
    print(json.dumps({"change": args.change, **brief,
                      "json": str(out / f"adapt-{args.change}.json"),
                      "png": str(out / f"adapt-{args.change}.png")}))
    return 0

