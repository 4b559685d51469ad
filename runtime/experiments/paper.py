"""`hrc-cell paper`: regenerate the paper's Tables I-III on the simulated cells into a report.

Table I   paper-sim with staircases of K = 3, 5, 10, 20 levels (thresholds evenly spaced up to
          2 m): test MSE of the predictor, with the paper's layer counts (5, 5, 6, 6), with the
          count a grid search over 5-8 layers picks by validation MSE, and on the blocked split.
Table II  paper-sim, K = 5 world: greedy with the K = 5 model, greedy with a model trained on a
          K = 3 world (greedy-inacc-1), greedy with a model trained on thresholds x1.2
          (greedy-inacc-2), random.
Table III paper-real (the busy operator), variants 1 and 2: random, round-robin, reactive,
          the paper's greedy (greedy-paper: 12 inputs, mean s over w) and Monte Carlo (its
          18 s model, planning during the pick), the cell's own model (motion inputs, the
          place-time target) under greedy and monte-carlo-ops, and the oracle (the upper bound
          of a one-step scheduler).

Everything is written under the output directory: datasets, models (with heatmaps), the
evaluation JSON files, the s histograms, and ``report.md`` with the tables beside the paper's.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from runtime.collect import collect
from runtime.config import CellConfig, load_scenario
from runtime.experiments.evaluation import (
    PAPER_LAYERS,
    PAPER_MSE_E3,
    PAPER_REAL,
    PAPER_SIM,
    run_evaluation,
)

DATA_MINUTES = {"paper-sim": 240.0, "paper-real": 240.0}


def staircase_world(cfg: CellConfig, k: int, d_max_m: float = 2.0,
                    inflation: float = 1.0) -> CellConfig:
    """The paper's simulated staircase: K levels evenly spaced in [0, 1], K-1 thresholds evenly
    spaced up to d_max."""
    levels = tuple(float(v) for v in np.linspace(0.0, 1.0, k))
    th = tuple(float(v) for v in np.linspace(d_max_m / (k - 1), d_max_m, k - 1))
    return cfg.with_safety(kind="staircase", levels=levels, thresholds_m=th, inflation=inflation)


def _train(data: Path, cfg: CellConfig, out: Path, horizon_s: float, layers: int | None = None,
           split: str | None = None, features: str = "paper", target: str = "mean_s"):
    """The paper's model (its 12 inputs, the mean s target) unless told otherwise."""
    from runtime.learning.train import train_from_dataset

    return train_from_dataset(data, cfg, out, horizon_s=horizon_s, hidden_layers=layers,
                              split=split, feature_set=features, target=target)


def _dataset(cfg: CellConfig, out: Path, minutes: float, seed: int) -> Path:
    if not (out / "samples.csv").exists():
        collect(cfg, minutes, out, seed=seed, progress=False)
    return out


TABLE1_K = (3, 5, 10, 20)
#: the paper: "The only hyper-parameter is the number of hidden layers ... the choice of the
#: number of hidden layers can be easily automatized through grid search"
LAYER_GRID = (5, 6, 7, 8)


def _train_job(job: tuple) -> dict:
    """One Table I training (run in a worker process): the figures of the model it writes."""
    k, data, world, model_dir, layers, split = job
    res = _train(Path(data), world, Path(model_dir), world.learning.horizon_s, layers,
                 split=split)
    return {"k": k, "layers": layers, "split": split, "k_estimated": res.k,
            "test_mse": res.test_mse, "val_mse": float(res.model.meta["val_mse"]),
            "epochs": res.epochs}


def table1(sim: CellConfig, out: Path, minutes: float, ks: tuple[int, ...] = TABLE1_K,
           grid: tuple[int, ...] = LAYER_GRID, workers: int = 2) -> list[dict]:
    """Table I: per K, a paper-sim world with that staircase, a data set, and networks trained
    with every layer count of ``grid`` and the paper's (split by sample), and one with the
    paper's count on the blocked split. The grid's pick is the lowest validation MSE, as
    `hrc-cell train --layer-grid` picks it (same seed, same split: the same networks). The
    trainings run in ``workers`` processes (one thread each). Returns one row per K."""
    import multiprocessing as mp

    jobs = []
    for k in ks:
        world = staircase_world(sim, k)
        base = out / f"sim-k{k}"
        data = _dataset(world, base / "data", minutes, seed=k)
        for layers in sorted(set(grid) | {PAPER_LAYERS[k]}):
            name = "model" if layers == PAPER_LAYERS[k] else f"model-L{layers}"
            jobs.append((k, str(data), world, str(base / name), layers, "random"))
        jobs.append((k, str(data), world, str(base / "model-blocked"), PAPER_LAYERS[k],
                     "blocked"))
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            done = pool.map(_train_job, jobs, chunksize=1)
    else:
        done = [_train_job(j) for j in jobs]
    rows = []
    for k in ks:
        mine = [d for d in done if d["k"] == k]
        paper = next(d for d in mine if d["split"] == "random" and d["layers"] == PAPER_LAYERS[k])
        blocked = next(d for d in mine if d["split"] == "blocked")
        search = [d for d in mine if d["split"] == "random" and d["layers"] in grid]
        pick = min(search, key=lambda d: d["val_mse"])
        row = {"k": k, "k_estimated": paper["k_estimated"],
               "test_mse_x1e3": round(paper["test_mse"] * 1e3, 3),
               "test_mse_blocked_x1e3": round(blocked["test_mse"] * 1e3, 3),
               "paper_mse_x1e3": PAPER_MSE_E3[k], "paper_layers": PAPER_LAYERS[k],
               "grid_layers": pick["layers"],
               "grid_test_mse_x1e3": round(pick["test_mse"] * 1e3, 3),
               "layer_search": [{"hidden_layers": d["layers"],
                                 "val_mse_x1e3": round(d["val_mse"] * 1e3, 3),
                                 "test_mse_x1e3": round(d["test_mse"] * 1e3, 3),
                                 "epochs": d["epochs"]}
                                for d in sorted(search, key=lambda d: d["layers"])]}
        rows.append(row)
        print(f"Table I: K={k}: estimated K={row['k_estimated']}, test MSE "
              f"{row['test_mse_x1e3']:.2f}e-3 with {PAPER_LAYERS[k]} layers, "
              f"{row['grid_test_mse_x1e3']:.2f}e-3 with the grid's {pick['layers']} (blocked "
              f"split {row['test_mse_blocked_x1e3']:.2f}e-3)", flush=True)
    return rows


def table1_report(rows: list[dict]) -> list[str]:
    grid = ", ".join(str(e["hidden_layers"]) for e in rows[0]["layer_search"]) if rows else ""
    lines = ["## Table I: learning results for different K (paper-sim)", "",
             "Test MSE with the paper's 80/20 split by sample, and with whole 60 s stretches "
             "held out (`--split blocked`): at 10 Hz a test sample's neighbours 0.1 s away are "
             "in the training set under the first, so it also measures interpolation. The "
             "paper's layer counts first; then the count a grid search over "
             f"{grid} layers picks by validation MSE (`hrc-cell train --layer-grid`), as the "
             "paper suggests for its one hyper-parameter. The blocked split uses the paper's "
             "counts.", "",
             "| K (world) | K estimated | hidden layers (paper's) | test MSE x1e3 "
             "| grid: layers | grid: test MSE x1e3 | blocked split x1e3 | paper MSE x1e3 |",
             "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['k']} | {r['k_estimated']} | {r['paper_layers']} | "
              f"{r['test_mse_x1e3']:.2f} | {r['grid_layers']} | {r['grid_test_mse_x1e3']:.2f} | "
              f"{r['test_mse_blocked_x1e3']:.2f} | {r['paper_mse_x1e3']:.2f} |" for r in rows]
    return lines


def reproduce(out: Path, quick: bool = False, tables: tuple[int, ...] = (1, 2, 3)) -> int:
    """The tables asked for into ``out/report.md`` (Table II needs Table I's models: they are
    trained when 2 is asked for, and reported only when 1 is)."""
    t_all = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    runs = 8 if quick else 100  # Table II
    runs_real = 8 if quick else 50  # Table III: 7 policies x 2 variants x 40 tasks per run
    minutes = 30.0 if quick else None
    report = ["# hrc-cell: the paper's tables on the simulated cells", ""]
    figures: dict = {}

    if 1 in tables or 2 in tables:
        _tables_1_2(out, tables, runs, minutes, report, figures)
    if 3 in tables:
        _table_3(out, runs_real, minutes, report, figures)
    elapsed = time.perf_counter() - t_all
    report += ["", f"Regenerated by `hrc-cell paper --out {out}`{' --quick' if quick else ''}"
               f"{'' if tables == (1, 2, 3) else ' --tables ' + ','.join(map(str, tables))} "
               f"in {elapsed / 60:.1f} min; {runs} runs per policy in Table II, {runs_real} in "
               "Table III (Monte Carlo budget 0.05 s per decision)."]
    (out / "report.md").write_text("\n".join(report) + "\n")
    (out / "figures.json").write_text(json.dumps(figures, indent=2) + "\n")
    print(f"paper: report in {out / 'report.md'} ({elapsed / 60:.1f} min)")
    return 0


def _tables_1_2(out: Path, tables: tuple[int, ...], runs: int, minutes: float | None,
                report: list[str], figures: dict) -> None:
    # ---------------------------------------------------------------- Table I
    sim = load_scenario("paper-sim")
    t1 = table1(sim, out, minutes or DATA_MINUTES["paper-sim"])
    models_sim = {k: out / f"sim-k{k}" / "model" for k in TABLE1_K}
    if 1 in tables:
        report += table1_report(t1)
        figures["table1"] = t1
    if 2 not in tables:
        return

    # ---------------------------------------------------------------- Table II
    world5 = staircase_world(sim, 5)
    inflated = staircase_world(sim, 5, inflation=1.2)
    data_infl = _dataset(inflated, out / "sim-k5-x1.2" / "data",
                         minutes or DATA_MINUTES["paper-sim"], seed=55)
    _train(data_infl, inflated, out / "sim-k5-x1.2" / "model", inflated.learning.horizon_s, 5)
    extra = {"k5": str(models_sim[5]), "k3": str(models_sim[3]),
             "x12": str(out / "sim-k5-x1.2" / "model")}
    stats, table = run_evaluation(
        world5, ["greedy", "greedy-inacc-1", "greedy-inacc-2", "random"], None, None, runs,
        1000, None, 0.1, json_path=str(out / "table2.json"),
        plot=str(out / "table2_scaling_hist.png"),
        model_for={"greedy": "k5", "greedy-inacc-1": "k3", "greedy-inacc-2": "x12"},
        aliases={"greedy-inacc-1": "greedy", "greedy-inacc-2": "greedy"},
        extra_models=extra, paper=PAPER_SIM,
        title=f"Table II: paper-sim K=5, {runs} runs")
    print(table, flush=True)
    report += ["", "## Table II: simulation results (paper-sim, K = 5)", "", "```", table, "```"]
    figures["table2"] = {k: v.to_json() for k, v in stats.items()}


def _table_3(out: Path, runs_real: int, minutes: float | None, report: list[str],
             figures: dict) -> None:
    # ---------------------------------------------------------------- Table III
    from runtime.jobs import ModelSpec, ensure_models

    real = load_scenario("paper-real")
    data = _dataset(real, out / "real" / "data", minutes or DATA_MINUTES["paper-real"], seed=7)
    ensure_models(real, data, out / "real", [
        ModelSpec("model-greedy", {"features": "paper", "target": "mean_s"}),
        ModelSpec("model-mc", {"features": "paper", "target": "mean_s",
                               "horizon_s": real.learning.mc_horizon_s}),
        ModelSpec("model-cell")], log=lambda m: print(f"paper: {m}", flush=True))
    report += ["", "## Table III: paper-real (the busy operator), variants 1 and 2", "",
               "greedy-paper and monte-carlo are the paper's method (12 inputs, mean s over "
               f"w = {real.learning.horizon_s:g} s and {real.learning.mc_horizon_s:g} s); "
               f"greedy and monte-carlo-ops use the cell's model ({real.learning.features} "
               f"inputs, target {real.learning.target}).", ""]
    for v in (1, 2):
        cfg = real.with_variant(v)
        stats, table = run_evaluation(
            cfg, ["random", "round-robin", "reactive", "greedy-paper", "monte-carlo",
                  "greedy", "monte-carlo-ops", "oracle"],
            str(out / "real" / "model-cell"), str(out / "real" / "model-mc"), runs_real, 1000,
            None, 0.05, json_path=str(out / f"table3_v{v}.json"),
            plot=str(out / f"table3_v{v}_scaling_hist.png"), paper=PAPER_REAL[v],
            model_for={"greedy-paper": "paper", "monte-carlo": "mc", "greedy": "main",
                       "monte-carlo-ops": "main"},
            aliases={"greedy-paper": "greedy"},
            extra_models={"paper": str(out / "real" / "model-greedy")})
        print(table, flush=True)
        report += ["```", table, "```", ""]
        figures[f"table3_v{v}"] = {k: s.to_json() for k, s in stats.items()}

