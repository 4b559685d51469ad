"""Sub-commands of the learning pipeline: collect, train, evaluate, spread, demo, paper,
scenarios."""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

from runtime.sweep import SweepError, add_cluster_arguments


def _positive(kind):
    """argparse type: a number of ``kind`` above zero."""
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be above 0, not {text}")
        return v
    parse.__name__ = kind.__name__
    return parse


POS_INT, POS_FLOAT = _positive(int), _positive(float)


def _layer_grid(text: str) -> tuple[int, ...]:
    """argparse type: distinct layer counts above zero, comma-separated (``5,6,7``)."""
    counts = tuple(POS_INT(v) for v in text.split(","))
    if len(set(counts)) != len(counts):
        raise argparse.ArgumentTypeError(f"layer counts repeated: {text}")
    return counts


_layer_grid.__name__ = "layer counts"


def _ema_decay(text: str) -> float:
    """argparse type: a moving-average decay in [0, 1)."""
    v = float(text)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a decay in [0, 1), got {text}")
    return v


_ema_decay.__name__ = "decay"


def _user_errors(name: str):
    """Print a bad input's message (it names the file and the field) instead of a traceback,
    exit status 2."""
    def wrap(fn):
        @functools.wraps(fn)
        def run(args) -> int:
            try:
                return fn(args)
            except (ValueError, OSError, SweepError) as e:
                print(f"hrc-cell {name}: {e}", file=sys.stderr)
                return 2
        return run
    return wrap


DEFAULT_EVAL_POLICIES = ("random,round-robin,reactive,greedy,monte-carlo,monte-carlo-fresh,"
                         "monte-carlo-ops,oracle")


def register(sub: argparse._SubParsersAction) -> None:
    from runtime.config import FEATURE_SET_NAMES, TARGET_NAMES, TRAIN_SPLITS

    p = sub.add_parser("scenarios", help="list the packaged scenarios (or generate a cell)")
    p.set_defaults(func=cmd_scenarios)
    g = p.add_subparsers(dest="action", metavar="ACTION").add_parser(
        "generate", help="write a random but plausible cell drawn from a seed (--scenario "
        "gen:SEED loads the same cell without a file; runtime/cellgen)")
    g.add_argument("--seed", type=int, required=True, help="the cell's seed (tuning: 1-999, "
                   "held out: 10000-10999, report only)")
    g.add_argument("--out", help="the TOML file to write (default: stdout)")

    p = sub.add_parser("collect", help="collect training data on the simulated cell (random "
                       "policy, or a heuristic with an exploration share), each decision "
                       "recorded with its probability")
    p.add_argument("--scenario", default="paper-real", help="packaged name or a TOML file")
    p.add_argument("--minutes", type=POS_FLOAT, required=True, help="minutes of cell time")
    p.add_argument("--out", required=True, help="dataset directory (appended to if it exists)")
    p.add_argument("--variant", type=int, choices=(1, 2))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", default="random", help="collect policy: random, round-robin, "
                   "reactive, nearest-reactive (or a learned one with --model)")
    p.add_argument("--explore", type=float, default=0.0, help="exploration share in [0, 1]: "
                   "the policy's box replaced by another one drawn uniformly "
                   "(runtime/collect.py)")
    p.add_argument("--model", help="model directory, for a learned collect policy")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("train", help="train the slowdown predictor on a dataset")
    p.add_argument("--data", required=True, help="dataset directory")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--scenario", help="scenario to check the model against (default: the "
                   "dataset's)")
    p.add_argument("--horizon-s", type=POS_FLOAT, help="prediction window w in seconds "
                   "(default: the scenario's learning.horizon_s)")
    p.add_argument("--k", type=POS_INT, help="width of the Softmax layer (default: estimated by "
                   "clustering the observed s)")
    p.add_argument("--hidden-layers", type=POS_INT, help="hidden layers of the network "
                   "(default: the scenario's learning.hidden_layers)")
    p.add_argument("--layer-grid", type=_layer_grid, help="a grid search over the number of "
                   "hidden layers, e.g. 5,6,7,8: one network per count on the same split, the "
                   "lowest validation MSE kept (default: the scenario's learning.layer_grid)")
    p.add_argument("--ensemble", type=POS_INT, help="networks trained from different seeds, the "
                   "model predicts their mean (default: the scenario's learning.ensemble)")
    p.add_argument("--split", choices=TRAIN_SPLITS, help="80/20 train/test split: "
                   "by sample (the paper's) or by 60 s block, a more honest test MSE for "
                   "sessions the model has not seen (default: the scenario's learning.split)")
    p.add_argument("--ema-decay", type=_ema_decay, help="keep the moving average of the "
                   "weights over the optimizer's steps with this decay, 0 for the last weights "
                   "(default: the scenario's learning.ema_decay)")
    p.add_argument("--features", choices=FEATURE_SET_NAMES, help="the network's inputs: the "
                   "paper's (x_r, x_h, g_r, g_h) or motion (also the operator's velocity and the "
                   "time spent in the current operation) (default: the scenario's "
                   "learning.features)")
    p.add_argument("--target", choices=TARGET_NAMES, help="what the network predicts: the "
                   "paper's mean s over the horizon, or place_s, the time to the end of the "
                   "place action (default: the scenario's learning.target)")
    p.add_argument("--goal-sigma-m", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="compare policies on the simulated cell, or (--data) "
                       "estimate them from a recorded collection (off-policy, runtime/ope.py)")
    p.add_argument("--scenario", help="packaged name or a TOML file (default: with --model the "
                   "model's cell, with --data the data set's, else paper-real)")
    p.add_argument("--data", help="estimate the policies from this collection's decision "
                   "records instead of simulating (no simulator: what a real cell has)")
    p.add_argument("--method", choices=("dr", "ips"), default="dr", help="with --data: doubly "
                   "robust with the model as control variate, or inverse propensity")
    p.add_argument("--variant", type=int, choices=(1, 2))
    p.add_argument("--model", help="model directory (greedy; monte-carlo too without "
                   "--mc-model)")
    p.add_argument("--mc-model", help="model for monte-carlo (trained with its longer horizon)")
    p.add_argument("--policies", default=DEFAULT_EVAL_POLICIES)
    p.add_argument("--runs", type=POS_INT, default=20)
    p.add_argument("--tasks", type=POS_INT, help="tasks per run (default: the scenario's)")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--mc-budget-s", type=POS_FLOAT, default=0.1,
                   help="Monte Carlo time budget per decision (wall clock)")
    p.add_argument("--workers", type=POS_INT)
    p.add_argument("--json", help="write the results as JSON")
    p.add_argument("--plot", help="write the histogram of s per policy (PNG)")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("demo", help="collect, train and evaluate on paper-real, end to end")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--minutes", type=POS_FLOAT, default=180.0, help="minutes of data to collect")
    p.add_argument("--runs", type=POS_INT, default=20)
    p.add_argument("--variant", type=int, default=1, choices=(1, 2))
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("spread", help="collect, train and evaluate several times: how much a "
                       "learned policy's result depends on its training data")
    p.add_argument("--scenario", default="paper-real", help="packaged name or a TOML file")
    p.add_argument("--variant", type=int, choices=(1, 2), help="variant to evaluate (the data "
                   "is collected on the scenario as packaged)")
    p.add_argument("--out", default="out/spread", help="directory for the data sets and "
                   "models (reused when already there) and spread-vVARIANT.json")
    p.add_argument("--data-seeds", default="7,21,31,11",
                   help="one data collection and training per seed (comma-separated)")
    p.add_argument("--minutes", type=POS_FLOAT, default=240.0, help="minutes of data per seed")
    p.add_argument("--policies", default="greedy",
                   help="learned policies to compare (random and the oracle always run)")
    p.add_argument("--runs", type=POS_INT, default=50)
    p.add_argument("--tasks", type=POS_INT, help="tasks per run (default: the scenario's)")
    p.add_argument("--seed", type=int, default=1000, help="seed of the evaluation runs")
    p.add_argument("--mc-budget-s", type=POS_FLOAT, default=0.1)
    p.add_argument("--workers", type=POS_INT)
    p.add_argument("--json", help="also write the results here (always: "
                   "OUT/spread-vVARIANT.json)")
    add_cluster_arguments(p)
    p.set_defaults(func=cmd_spread)

    p = sub.add_parser("suite", help="collect, train and evaluate every cell of the scenario "
                       "suite: which policy for which cell, in one table")
    p.add_argument("--scenarios", help="comma-separated packaged names or TOML files "
                   "(default: the suite, " + ", ".join(_suite_names()) + ")")
    p.add_argument("--out", default="out/suite", help="directory for the data sets, models "
                   "(reused when already there) and suite.json")
    p.add_argument("--minutes", type=POS_FLOAT, default=180.0, help="minutes of data per cell")
    p.add_argument("--runs", type=POS_INT, default=20)
    p.add_argument("--tasks", type=POS_INT, help="tasks per run (default: each cell's)")
    p.add_argument("--variants", default="1,2", help="variants to evaluate (comma-separated)")
    p.add_argument("--seed", type=int, default=1000, help="seed of the evaluation runs")
    p.add_argument("--data-seed", type=int, default=0)
    p.add_argument("--mc-budget-s", type=POS_FLOAT, default=0.05)
    p.add_argument("--workers", type=POS_INT)
    p.add_argument("--max-epochs", type=POS_INT, help="cap the trainings (a quick look; "
                   "default: each cell's learning.max_epochs)")
    add_cluster_arguments(p)
    p.set_defaults(func=cmd_suite)

    p = sub.add_parser("paper", help="regenerate the paper's Tables I-III into a report")
    p.add_argument("--out", default="out/paper")
    p.add_argument("--quick", action="store_true", help="fewer runs (a smoke test)")
    p.add_argument("--tables", default="1,2,3", help="which tables (comma-separated: 1, 2, 3; "
                   "Table III alone skips the paper-sim trainings)")
    p.set_defaults(func=cmd_paper)


@_user_errors("scenarios")
def cmd_scenarios(args) -> int:
    from runtime.config import load_scenario, scenario_names

    if getattr(args, "action", None) == "generate":
        from runtime.cellgen import generate_cell_toml

        text = generate_cell_toml(args.seed)
        if args.out is None:
            sys.stdout.write(text)
        else:
            Path(args.out).write_text(text, encoding="utf-8")
            print(f"wrote gen-{args.seed} to {args.out} (--scenario gen:{args.seed} is the same "
                  "cell)")
        return 0
    for n in scenario_names():
        c = load_scenario(n)
        print(f"{n:<16} {c.description}")
    return 0


@_user_errors("collect")
def cmd_collect(args) -> int:
    from runtime.collect import collect
    from runtime.config import load_scenario

    cfg = load_scenario(args.scenario)
    if args.variant:
        cfg = cfg.with_variant(args.variant)
    model = None
    if args.model:
        from runtime.learning.model import SlowdownModel

        model = SlowdownModel.load(args.model, cfg)
    t0 = time.perf_counter()
    n = collect(cfg, args.minutes, args.out, args.seed, policy=args.policy,
                explore=args.explore, model=model)
    print(f"collected {n} samples ({n * 0.1 / 60:.1f} min of cell time) into {args.out} in "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


@_user_errors("train")
def cmd_train(args) -> int:
    from runtime.cells import cell_of_dataset
    from runtime.learning.choice import train_for_cell

    cfg = cell_of_dataset(args.data, args.scenario,
                          note=lambda m: print(f"hrc-cell train: {m}", file=sys.stderr))
    res = train_for_cell(args.data, cfg, args.out, horizon_s=args.horizon_s, seed=args.seed,
                         progress=True, k=args.k, hidden_layers=args.hidden_layers,
                         ensemble=args.ensemble, split=args.split, layer_grid=args.layer_grid,
                         ema_decay=args.ema_decay, feature_set=args.features,
                         target=args.target, goal_sigma_m=args.goal_sigma_m,
                         log=lambda m: print(f"hrc-cell train: {m}", file=sys.stderr))
    print(json.dumps({"model": str(args.out), "k": res.k, "horizon_s": res.model.horizon_s,
                      "ensemble": res.model.meta["ensemble"],
                      "split": res.model.meta["split"]["kind"],
                      "hidden_layers": res.model.meta["hidden_layers"],
                      "ema_decay": res.model.meta["ema_decay"],
                      "features": res.model.feature_set, "target": res.model.target,
                      **({"layer_search": res.model.meta["layer_search"]}
                         if "layer_search" in res.model.meta else {}),
                      **({"choice": res.model.meta["choice"]["why"]}
                         if "choice" in res.model.meta else {}),
                      "test_mse": round(res.test_mse, 6), "epochs": res.epochs,
                      "train_s": round(res.train_s, 1), "n_train": res.n_train,
                      "n_test": res.n_test}))
    return 0


@_user_errors("evaluate")
def cmd_evaluate(args) -> int:
    from runtime.config import load_scenario
    from runtime.experiments.evaluation import run_evaluation

    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    if args.data:
        from runtime.ope import evaluate_log

        _, text = evaluate_log(args.data, policies, args.model, args.method, args.json,
                               scenario=args.scenario, variant=args.variant,
                               policies_given=args.policies != DEFAULT_EVAL_POLICIES)
        print(text)
        return 0
    if args.model and not args.scenario:  # the model's cell, as `models add` finds it
        from runtime.cells import cell_of_model

        cfg = cell_of_model(args.model, note=lambda m: print(f"hrc-cell evaluate: {m}",
                                                              file=sys.stderr))
    else:
        cfg = load_scenario(args.scenario or "paper-real")
    if args.variant:
        cfg = cfg.with_variant(args.variant)
    _, table = run_evaluation(cfg, policies, args.model, args.mc_model, args.runs, args.seed,
                              args.tasks, args.mc_budget_s, args.workers, args.json, args.plot)
    print(table)
    return 0


DEMO_POLICIES = ["random", "round-robin", "reactive", "nearest-reactive", "greedy-paper",
                 "greedy", "monte-carlo-ops", "oracle"]


@_user_errors("demo")
def cmd_demo(args) -> int:
    """paper-real's busy operator, end to end: collect, choose the cell's model from the data
    (as on a cell nobody tuned: runtime/learning/choice.py) and train it beside the paper's,
    evaluate every policy against the same operator runs, and say what the learned scheduler
    gains over random and over reactive."""
    from runtime.config import load_scenario
    from runtime.experiments.suite import ALIASES, MODEL_FOR, summarize
    from runtime.jobs import PAPER_MODEL, ModelSpec, ensure_dataset, ensure_models
    from runtime.learning.model import META

    # the cell's model chosen from its data, as on a cell nobody tuned (runtime/learning/
    # choice.py), not paper-real's hand-written [learning] table
    cell_model = ModelSpec("model", {"features": "auto", "target": "auto"})

    def log(m: str) -> None:
        print(f"demo: {m}", flush=True)

    out = Path(args.out)
    cfg = load_scenario("paper-real").with_variant(args.variant)
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    data = ensure_dataset(cfg, out / "data", args.minutes, seed=0, log=log)
    log(f"data ready in {time.perf_counter() - t0:.0f} s ({data})")
    t0 = time.perf_counter()
    dirs = ensure_models(cfg, data, out, [cell_model, PAPER_MODEL], log=log)
    meta = json.loads((dirs[cell_model.name] / META).read_text())
    chosen = f"{meta['feature_set']} inputs, target {meta['target']}"
    log(f"models ready in {time.perf_counter() - t0:.0f} s: {dirs[cell_model.name]} "
        f"({chosen}, chosen from the data: {meta['choice']['why']}) and "
        f"{dirs[PAPER_MODEL.name]} (the paper's: 12 inputs, mean s over "
        f"{cfg.learning.horizon_s:g} s); heatmaps beside them")
    from runtime.experiments.evaluation import run_evaluation

    t0 = time.perf_counter()
    stats, table = run_evaluation(
        cfg, DEMO_POLICIES, str(dirs[cell_model.name]), None, args.runs, 1000, None, 0.05,
        json_path=str(out / "evaluation.json"), plot=str(out / "scaling_hist.png"),
        model_for=MODEL_FOR, aliases=ALIASES,
        extra_models={"paper": str(dirs[PAPER_MODEL.name])})
    log(f"evaluated in {time.perf_counter() - t0:.0f} s")
    print(table)
    s = summarize(stats)
    g = s["policies"]["greedy"]
    gp = s["policies"]["greedy-paper"]
    print(f"demo: results in {out}/evaluation.json, {out}/scaling_hist.png "
          f"({(time.perf_counter() - t_all) / 60:.1f} min)")
    print(f"demo: greedy-paper (the paper's model) {gp['exec_time_s']:.1f} s per task: "
          f"{gp['vs_random']:.2f}x random, {gp['vs_reactive']:.2f}x reactive")
    print(f"demo: the learned scheduler (greedy on the model chosen from the data, {chosen}) "
          f"{g['exec_time_s']:.1f} s per task: {g['vs_random']:.2f}x random, "
          f"{g['vs_reactive']:.2f}x reactive, "
          f"{(g['oracle_gain_share'] or 0) * 100:.0f}% of the oracle's gain over random")
    return 0


@_user_errors("spread")
def cmd_spread(args) -> int:
    from runtime.config import load_scenario
    from runtime.experiments.spread import format_spread, spread

    cfg = load_scenario(args.scenario)
    try:
        seeds = [int(v) for v in args.data_seeds.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--data-seeds: not a comma-separated list of integers: "
                         f"{args.data_seeds!r}") from None
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    doc = spread(cfg, Path(args.out), seeds, args.minutes, policies, args.runs, args.seed,
                 args.tasks, args.mc_budget_s, args.workers, args.variant,
                 log=lambda m: print(m, file=sys.stderr, flush=True), cluster=args.cluster,
                 shared_dir=Path(args.shared_dir) if args.shared_dir else None)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    print(format_spread(doc))
    return 0


def _suite_names() -> tuple[str, ...]:
    from runtime.experiments.suite import SUITE

    return SUITE


@_user_errors("suite")
def cmd_suite(args) -> int:
    from runtime.experiments.suite import format_suite, run_suite

    try:
        variants = tuple(int(v) for v in args.variants.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--variants: not a comma-separated list of 1 and 2: "
                         f"{args.variants!r}") from None
    if not variants or any(v not in (1, 2) for v in variants):
        raise ValueError(f"--variants: expected 1, 2 or 1,2, got {args.variants!r}")
    names = [s.strip() for s in args.scenarios.split(",") if s.strip()] if args.scenarios \
        else None
    doc = run_suite(Path(args.out), names, args.minutes, args.runs, args.seed, variants,
                    args.tasks, args.data_seed, args.mc_budget_s, args.workers,
                    max_epochs=args.max_epochs,
                    log=lambda m: print(m, file=sys.stderr, flush=True), cluster=args.cluster,
                    shared_dir=Path(args.shared_dir) if args.shared_dir else None)
    print(format_suite(doc))
    print(f"suite: {Path(args.out) / 'suite.json'} ({doc['elapsed_s'] / 60:.1f} min)")
    return 0


@_user_errors("paper")
def cmd_paper(args) -> int:
    from runtime.experiments.paper import reproduce

    try:
        tables = tuple(sorted({int(v) for v in args.tables.split(",") if v.strip()}))
    except ValueError:
        tables = ()
    if not tables or any(t not in (1, 2, 3) for t in tables):
        raise ValueError(f"--tables: expected a comma-separated subset of 1,2,3, got "
                         f"{args.tables!r}")
    return reproduce(Path(args.out), quick=args.quick, tables=tables)
