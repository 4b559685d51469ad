"""`hrc-cell spread`: how much a learned policy's result depends on the data it was trained on.

One evaluation of one trained model says little: on this cell greedy's margin over random moves
by several percent from one 240-minute data collection to the next (README, "Results"). This
collects N data sets with different seeds, trains a model on each, and evaluates the learned
policies of every model against the same seeded operator runs. random and the oracle do not
depend on a model, so they are evaluated once. Per training it reports the execution time per
task, the ratio to random and the share of the oracle's gain over random that the policy gets;
then mean, min and max over the trainings, beside the paper's margin.

The data sets are collected on the scenario as packaged (as `hrc-cell paper` does) whatever
variant is evaluated. Data sets and models are written under the output directory and reused
when they are already there (a data set is only collected when its samples.csv is missing, a
model only trained when its model.json is missing), so an interrupted spread resumes and a
second call only evaluates.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from runtime.config import CellConfig

#: the paper's margin of greedy over random (Table III: 18.6 / 24.7 and 20.2 / 24.9, rounded as
#: issue 2 states it)
TARGET_RATIO = {1: 0.81, 2: 0.85}
TARGET_ORACLE_SHARE = 0.70
LEARNED = ("greedy", "monte-carlo", "monte-carlo-fresh", "monte-carlo-ops")


@dataclass
class Training:
    data_seed: int
    data: Path
    model: Path
    data_min: float
    test_mse: float
    policies: dict[str, dict]  # label -> {"exec_time_s_mean", "ratio_to_random", ...}


def _ratio_and_share(t: float, random_t: float, oracle_t: float) -> tuple[float, float | None]:
    ratio = t / random_t
    gain = random_t - oracle_t
    return ratio, ((random_t - t) / gain if gain > 0 else None)


def _train_task(cfg: CellConfig, data: Path, model: Path, horizon_s: float) -> float:
    """A unit of work: the model of one data seed trained with the scenario's settings and
    ``horizon_s``; its test MSE."""
    from runtime.learning.choice import train_for_cell

    return float(train_for_cell(data, cfg, model, horizon_s=horizon_s, workers=1).test_mse)


def spread(cfg: CellConfig, out: Path, data_seeds: list[int], minutes: float,
           policies: list[str], runs: int, seed: int, tasks: int | None = None,
           mc_budget_s: float = 0.1, workers: int | None = None, variant: int | None = None,
           log=print, cluster: str = "local", shared_dir: Path | None = None) -> dict:
    """Collect (on ``cfg`` as given) and train once per data seed, evaluate on ``variant``
    (default: cfg's); returns the JSON document, also written to ``out/spread-v{variant}.json``.
    Evaluating the other variant with the same ``out`` reuses the data sets and models, as
    `hrc-cell paper` evaluates both variants with one model. Every collection, training and
    batch of evaluation runs is a task of one sweep (runtime/sweep.py) on ``cluster`` ("local":
    up to ``workers`` processes of this PC; or a Ray cluster), data sets and models under
    ``shared_dir`` (default ``out``: on a cluster, a directory every node sees)."""
    from runtime.dataset import DatasetError, load_dataset, read_meta
    from runtime.experiments.evaluation import evaluation_stats, evaluation_tasks
    from runtime.jobs import ensure_dataset
    from runtime.learning.model import META, ModelError, SlowdownModel
    from runtime.learning.train import SPLITS
    from runtime.sweep import Task, check_cluster, run_tasks

    def _trained(data: Path, fingerprint: str, model: Path, horizon_s: float) -> float:
        """Train unless the model is already there (then it must have been trained on this
        data set, ``fingerprint``, with this window, split, ensemble, layer count or grid, batch
        size and weight average);
        its test MSE either way."""
        if not (model / META).exists():  # (trained by the sweep)
            raise ModelError(model / META, "", "missing after the sweep that trains it")
        m = SlowdownModel.load(model, cfg)
        if m.meta["data"]["fingerprint"] != fingerprint:
            raise ModelError(model / META, "data.fingerprint",
                             f"trained on other data than {data}; delete {model} to retrain")
        lc = cfg.learning
        layers = (("layer_search", [e["hidden_layers"] for e in m.meta.get("layer_search", [])],
                   list(lc.layer_grid)) if lc.layer_grid
                  else ("hidden_layers", m.meta["hidden_layers"], lc.hidden_layers))
        for field, have, want in (("horizon_s", m.horizon_s, horizon_s),
                                  ("split.kind", m.meta["split"]["kind"], SPLITS[lc.split]),
                                  ("ensemble", m.meta.get("ensemble", 1), lc.ensemble), layers,
                                  ("batch_size", m.meta.get("batch_size", 2048), lc.batch_size),
                                  ("ema_decay", m.meta.get("ema_decay", 0.0), lc.ema_decay)):
            if have != want:
                raise ModelError(model / META, field, f"{have!r}, where this spread trains "
                                 f"with {want!r}; delete {model} to retrain")
        return float(m.meta["test_mse"])

    check_cluster(cluster)
    bad = [p for p in policies if p not in LEARNED]
    if bad:
        raise ValueError(f"spread compares learned policies ({', '.join(LEARNED)}); "
                         f"not {', '.join(bad)}")
    if not data_seeds:
        raise ValueError("spread needs at least one data seed")
    if len(set(data_seeds)) != len(data_seeds):
        raise ValueError(f"data seeds repeat: {data_seeds}")
    out.mkdir(parents=True, exist_ok=True)
    shared = Path(shared_dir) if shared_dir is not None else out
    t0 = time.perf_counter()
    ev = cfg.with_variant(variant) if variant else cfg
    ts = evaluation_tasks(ev, ["random", "oracle"], {}, runs=runs, seed=seed,
                          tasks_per_run=tasks, mc_budget_s=mc_budget_s,
                          prefix=f"{cfg.name}/base")
    seeds = {}
    for ds_seed in data_seeds:
        d, m = shared / f"data-{ds_seed}", shared / f"model-{ds_seed}"
        key = f"{cfg.name}/data-{ds_seed}"
        models = {"main": (m, cfg.learning.horizon_s)}
        if "monte-carlo" in policies:  # the paper's Monte Carlo plans with its longer window
            models["mc"] = (shared / f"model-mc-{ds_seed}", cfg.learning.mc_horizon_s)
        after: tuple[str, ...] = ()
        if not (d / "samples.csv").exists():
            ts.append(Task(f"{key}/collect", ensure_dataset, (cfg, d, minutes, ds_seed)))
            after = (ts[-1].key,)
        else:  # checked before any work: a data set of another cell, a model of other data
            recorded_on = read_meta(d).get("scenario")
            if recorded_on != cfg.name:
                raise DatasetError(d / "meta.json", "scenario",
                                   f"collected on the cell {recorded_on!r}, where this spread "
                                   f"runs {cfg.name!r}; pass --scenario {recorded_on} or "
                                   f"delete {d} to collect again")
            fp = load_dataset(d).fingerprint()
            for md, h in models.values():
                if (md / META).exists():
                    _trained(d, fp, md, h)
        trained = {}
        for k, (md, h) in models.items():
            if not (md / META).exists():
                ts.append(Task(f"{key}/train/{md.name}", _train_task, (cfg, d, md, h),
                               after=after, inputs=(str(d / "samples.csv"),)))
                trained[k] = (ts[-1].key,)
        ts += evaluation_tasks(ev, policies, {k: str(v[0]) for k, v in models.items()},
                               runs=runs, seed=seed, tasks_per_run=tasks,
                               mc_budget_s=mc_budget_s, prefix=key, after=trained)
        seeds[ds_seed] = (d, m, models)
    res = run_tasks(ts, cluster=cluster, workers=workers, label="spread", shared_dir=shared,
                    log=log)

    def stats_of(prefix: str, labels: list[str]) -> dict:
        return evaluation_stats(labels, [r for k, r in res.items()
                                         if k.startswith(f"{prefix}/evaluate/")])

    base = stats_of(f"{cfg.name}/base", ["random", "oracle"])
    random_t = base["random"].to_json()["exec_time_s_mean"]
    oracle_t = base["oracle"].to_json()["exec_time_s_mean"]
    log(f"spread: random {random_t:.2f} s, oracle {oracle_t:.2f} s per task "
        f"({runs} runs, seed {seed})")
    trainings: list[Training] = []
    for ds_seed, (d, m, models) in seeds.items():
        ds = load_dataset(d)  # read once: its length here, its fingerprint for the check
        recorded_on = read_meta(d).get("scenario")
        if recorded_on != cfg.name:
            raise DatasetError(d / "meta.json", "scenario",
                               f"collected on the cell {recorded_on!r}, where this spread runs "
                               f"{cfg.name!r}; pass --scenario {recorded_on} or delete {d} to "
                               "collect again")
        data_min = len(ds) * cfg.dt_s / 60.0
        if abs(data_min - minutes) > 0.05 * minutes + 1.0:
            log(f"spread: {d} holds {data_min:.0f} min of data, not the {minutes:g} asked for "
                "(collected earlier; delete it to collect again)")
        fp = ds.fingerprint()
        test_mse = _trained(d, fp, m, cfg.learning.horizon_s)
        if "mc" in models:
            _trained(d, fp, *models["mc"])
        stats = stats_of(f"{cfg.name}/data-{ds_seed}", list(policies))
        row = {}
        for p in policies:
            js = stats[p].to_json()
            ratio, share = _ratio_and_share(js["exec_time_s_mean"], random_t, oracle_t)
            row[p] = {**js, "ratio_to_random": round(ratio, 4),
                      "oracle_gain_share": None if share is None else round(share, 4)}
        trainings.append(Training(ds_seed, d, m, round(data_min, 1), test_mse, row))
        log(f"spread: data seed {ds_seed}: test MSE {test_mse * 1e3:.2f}e-3, "
            + ", ".join(f"{p} {row[p]['exec_time_s_mean']:.2f} s = "
                        f"{row[p]['ratio_to_random']:.3f}x random" for p in policies))
    summary = {}
    for p in policies:
        ratios = [t.policies[p]["ratio_to_random"] for t in trainings]
        shares = [t.policies[p]["oracle_gain_share"] for t in trainings]
        shares = [s for s in shares if s is not None]
        target = TARGET_RATIO.get(ev.variant)
        summary[p] = {
            "ratio_to_random_mean": round(sum(ratios) / len(ratios), 4),
            "ratio_to_random_min": min(ratios), "ratio_to_random_max": max(ratios),
            "oracle_gain_share_mean": round(sum(shares) / len(shares), 4) if shares else None,
            "oracle_gain_share_min": min(shares) if shares else None,
            "trainings_at_target_ratio": (sum(r <= target for r in ratios)
                                          if p == "greedy" and target else None),
            "trainings_at_target_oracle_share": (sum(s >= TARGET_ORACLE_SHARE for s in shares)
                                                 if p == "greedy" else None),
        }
    doc = {
        "scenario": cfg.name, "variant": ev.variant, "data_variant": cfg.variant,
        "runs": runs, "seed": seed, "tasks_per_run": tasks or ev.tasks_per_run,
        "data_minutes": minutes,
        "mc_budget_s": mc_budget_s,
        "random": base["random"].to_json(), "oracle": base["oracle"].to_json(),
        "trainings": [{"data_seed": t.data_seed, "data": str(t.data), "data_min": t.data_min,
                       "model": str(t.model), "test_mse": t.test_mse, "policies": t.policies}
                      for t in trainings],
        "summary": summary,
        "target": {"ratio_to_random": TARGET_RATIO.get(ev.variant),
                   "oracle_gain_share": TARGET_ORACLE_SHARE},
        "elapsed_s": round(time.perf_counter() - t0, 1),
    }
    (out / f"spread-v{ev.variant}.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


def format_spread(doc: dict) -> str:
    """The per-training rows and the summary as a text table."""
    pols = list(doc["summary"])
    lines = [f"{doc['scenario']}, variant {doc['variant']}: {len(doc['trainings'])} trainings on "
             f"{doc['data_minutes']:g} min of data each; {doc['runs']} runs x "
             f"{doc['tasks_per_run']} tasks, seed {doc['seed']}",
             f"random {doc['random']['exec_time_s_mean']:.2f} s, oracle "
             f"{doc['oracle']['exec_time_s_mean']:.2f} s per task"]
    head = f"{'data seed':>10} {'test MSE x1e3':>14}"
    for p in pols:
        head += f" | {p + ' [s]':>20} {'x random':>9} {'oracle %':>9}"
    lines += ["", head, "-" * len(head)]
    for t in doc["trainings"]:
        row = f"{t['data_seed']:>10} {t['test_mse'] * 1e3:>14.2f}"
        for p in pols:
            r = t["policies"][p]
            share = r["oracle_gain_share"]
            row += (f" | {r['exec_time_s_mean']:>20.2f} {r['ratio_to_random']:>9.3f} "
                    f"{'-' if share is None else f'{share * 100:.0f}':>9}")
        lines.append(row)
    lines.append("-" * len(head))
    for p in pols:
        s = doc["summary"][p]
        share = s["oracle_gain_share_mean"]
        txt = (f"{p}: x random mean {s['ratio_to_random_mean']:.3f} (min "
               f"{s['ratio_to_random_min']:.3f}, max {s['ratio_to_random_max']:.3f})")
        if share is not None:
            txt += (f"; oracle's gain mean {share * 100:.0f}% (min "
                    f"{s['oracle_gain_share_min'] * 100:.0f}%)")
        if s["trainings_at_target_ratio"] is not None:
            txt += (f"; at the paper's margin ({doc['target']['ratio_to_random']:.2f}x) in "
                    f"{s['trainings_at_target_ratio']} of {len(doc['trainings'])}")
        if s["trainings_at_target_oracle_share"] is not None:
            txt += (f", at {doc['target']['oracle_gain_share'] * 100:.0f}% of the oracle's gain "
                    f"in {s['trainings_at_target_oracle_share']}")
        lines.append(txt)
    return "\n".join(lines)
