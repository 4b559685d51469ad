"""Do new habits need new weights? The ops inputs (runtime/learning/features.py) against the
motion inputs after the operator's habits change (runtime/experiments/adaptation.py's ``habits``:
operations half as long, always in the same order, walking paths twice as spread), without
any training: each model's held-out error on place motions of the changed cell, as it is and,
for the ops model, with its operations model learned again from the first minutes of the
changed cell (what a retraining's untrained candidate, the running network with the recent
data's goals and operations, is: runtime/learning/retrain.py).

    .venv/bin/python bench/ops_habits.py --motion DIR --ops DIR [--scenario paper-real]
        [--early-tasks 20] [--eval-runs 3] [--seed 1] [--fine-tune] [--greedy-runs 4]

Both models must be of the same cell and target (place_s). Random-policy data of the changed
cell, seeded: ``--early-tasks`` tasks (the first minutes after the change) and ``--eval-runs``
runs of the scenario's tasks (the held-out data). Last stdout line:

{"changed": {VARIANT: {"mse_s2", "ranking_mse_s2", "places"}}, "unchanged": {...}, ...}

``--smoke`` (tests/bench: the code path, not the figures): two tiny models (10 min of paper-real
data, 3 epochs) trained in the run, 8 early tasks, 1 held-out run of 10 tasks, fine-tuned, greedy
on 1 run.

VARIANT: ``motion``, ``ops`` (the operations model it was trained with), ``ops_early_ops``
(learned from the early minutes), ``ops_eval_ops`` (learned from the held-out data itself: the
most a new operations model can give). ``ranking_mse_s2``: runtime/learning/validation.py's
ranking error (what greedy's choice depends on). ``--fine-tune``: also each model fine-tuned on
the early minutes (as a retraining's trained candidate: train_init "parent", the early data's
goal table), ``motion_tuned`` / ``ops_tuned``; and with ``--greedy-runs N`` greedy's execution
time per task on the changed cell, N runs of the scenario's tasks, the same operators for
every model (``greedy_exec_s``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.dataset import DatasetWriter, load_dataset  # noqa: E402
from runtime.episode import EpisodeRunner  # noqa: E402
from runtime.experiments.adaptation import changed_config  # noqa: E402
from runtime.learning.model import SlowdownModel  # noqa: E402
from runtime.learning.opmodel import OperationModel  # noqa: E402
from runtime.learning.validation import holdout_predictions, ranking_mse  # noqa: E402
from runtime.scheduling import make_policy  # noqa: E402


def record(cfg, out: Path, seeds: list[int], tasks: int):
    """Random-policy runs of ``cfg`` (one per seed), recorded as `hrc-cell collect` does."""
    w = DatasetWriter(out, cfg.name, cfg.dt_s, [a.button for a in cfg.human.areas],
                      [b.name for b in cfg.robot.boxes])
    for s in seeds:
        w.new_run()
        EpisodeRunner(cfg, seed=s, sink=w.sample,
                      policy_factory=lambda e, s=s: make_policy("random", cfg, seed=s)
                      ).run(tasks)
    w.close()
    return load_dataset(out)


def scores(model, ds, pick) -> dict:
    p, y, blocks = holdout_predictions(model, ds, pick)
    return {"mse_s2": round(float(np.mean((p - y) ** 2)), 4),
            "ranking_mse_s2": round(ranking_mse(p, y), 4), "places": int(blocks.max())}


def greedy_exec_s(cfg, model, seeds: list[int]) -> float:
    """Greedy with ``model`` on ``cfg``: the mean execution time per task [s] over the runs."""
    from runtime.scheduling.learned import GreedyPolicy

    ex = []
    for s in seeds:
        res = EpisodeRunner(cfg, seed=s, policy_factory=lambda e: GreedyPolicy(model)
                            ).run(cfg.tasks_per_run)
        ex.extend(t.exec_time_s for t in res.tasks)
    return round(float(np.mean(ex)), 3)


def fine_tuned(model, early, cfg):
    """The model trained further on ``early`` as a retraining's candidate is."""
    from runtime.learning.selection import recent_goal_table
    from runtime.learning.train import train_model

    goals, _ = recent_goal_table(early, model)
    lc = cfg.learning
    return train_model(early, horizon_s=model.horizon_s, max_epochs=lc.max_epochs,
                       batch_size=lc.batch_size, lr=lc.learning_rate, patience=lc.patience,
                       seed=0, feature_set=model.feature_set, target=model.target,
                       pick_m=cfg.robot.pick_position_m, goal_table=goals,
                       init_from=model).model


SMOKE_KEYS = ("changed.motion.mse_s2", "changed.ops.ranking_mse_s2", "unchanged", "greedy_exec_s",
              "wall_s")


def smoke_models(tmp: Path, cfg) -> tuple[str, str]:
    """Two tiny models of ``cfg`` (motion and ops inputs, target place_s) for ``--smoke``."""
    from runtime.collect import collect
    from runtime.learning.train import train_from_dataset

    collect(cfg, 10.0, tmp / "data", seed=5, progress=False)
    small = replace(cfg, learning=replace(cfg.learning, max_epochs=3))
    for f in ("motion", "ops"):
        train_from_dataset(tmp / "data", small, tmp / f, feature_set=f, target="place_s")
    return str(tmp / "motion"), str(tmp / "ops")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper-real")
    ap.add_argument("--motion", help="a motion-input model of the cell")
    ap.add_argument("--ops", help="an ops-input model of the cell")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--early-tasks", type=int, default=20)
    ap.add_argument("--eval-runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fine-tune", action="store_true")
    ap.add_argument("--greedy-runs", type=int, default=0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    cfg = load_scenario(args.scenario)
    smoke_dir = None
    if args.smoke:
        smoke_dir = tempfile.TemporaryDirectory()
        args.motion, args.ops = smoke_models(Path(smoke_dir.name), cfg)
        args.early_tasks, args.eval_runs, args.fine_tune, args.greedy_runs = 8, 1, True, 1
        cfg = replace(cfg, tasks_per_run=10, learning=replace(cfg.learning, max_epochs=3))
    elif not (args.motion and args.ops):
        ap.error("--motion and --ops are required (or --smoke)")
    new = changed_config(cfg, "habits")
    pick = cfg.robot.pick_position_m
    motion, ops = SlowdownModel.load(args.motion, cfg), SlowdownModel.load(args.ops, cfg)
    if ops.feature_set != "ops" or motion.feature_set != "motion":
        raise SystemExit(f"{args.ops} must be an ops model, {args.motion} a motion model")
    base = 1000 * args.seed
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        early = record(new, Path(tmp) / "early", [base], args.early_tasks)
        seeds = [base + 1 + i for i in range(args.eval_runs)]
        held = record(new, Path(tmp) / "held", seeds, cfg.tasks_per_run)
        same = record(cfg, Path(tmp) / "same", seeds, cfg.tasks_per_run)
        learned = {"early": OperationModel.from_json(OperationModel.from_dataset(early)
                                                     .to_json()),
                   "eval": OperationModel.from_json(OperationModel.from_dataset(held)
                                                    .to_json())}
        out["changed"] = {"motion": scores(motion, held, pick), "ops": scores(ops, held, pick)}
        for k, om in learned.items():
            out["changed"][f"ops_{k}_ops"] = scores(replace(ops, operations=om), held, pick)
        out["unchanged"] = {"motion": scores(motion, same, pick), "ops": scores(ops, same, pick)}
        models = {"motion": motion, "ops": ops}
        if args.fine_tune:
            for k in ("motion", "ops"):
                models[f"{k}_tuned"] = m = fine_tuned(models[k], early, cfg)
                out["changed"][f"{k}_tuned"] = scores(m, held, pick)
        if args.greedy_runs:
            gseeds = [base + 100 + i for i in range(args.greedy_runs)]
            out["greedy_exec_s"] = {k: greedy_exec_s(new, m, gseeds) for k, m in models.items()}
        out["early_min"] = round(float(early.t_s[-1] - early.t_s[0]) / 60, 2)
        out["ops_task_s"] = {"trained": ops.operations.task_s, "early": learned["early"].task_s}
    out.update({"scenario": cfg.name, "seed": args.seed, "motion": args.motion,
                "ops": args.ops, "wall_s": round(time.perf_counter() - t0, 1)})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
