"""`hrc-cell paper`: regenerate the paper's Tables I-III on the simulated cells into a report.

Table I   paper-sim with staircases of K = 3, 5, 10, 20 levels (thresholds evenly spaced up to
          2 m): test MSE of the predictor, with the paper's layer counts (5, 5, 6, 6).
Table II  paper-sim, K = 5 world: greedy with the K = 5 model, greedy with a model trained on a
          K = 3 world (greedy-inacc-1), greedy with a model trained on thresholds x1.2
          (greedy-inacc-2), random.
Table III paper-real, variants 1 and 2: random, round-robin, reactive, greedy, monte-carlo,
          and the oracle (the upper bound of a one-step scheduler).

Everything is written under the output directory: datasets, models (with heatmaps), the
evaluation JSON files, the s histograms, and ``report.md`` with the tables beside the paper's.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from runtime.commands import collect, run_evaluation
from runtime.config import CellConfig, load_scenario
from runtime.evaluation import PAPER_LAYERS, PAPER_MSE_E3, PAPER_REAL, PAPER_SIM

DATA_MINUTES = {"paper-sim": 240.0, "paper-real": 240.0}


def staircase_world(cfg: CellConfig, k: int, d_max_m: float = 2.0,
                    inflation: float = 1.0) -> CellConfig:
    """The paper's simulated staircase: K levels evenly spaced in [0, 1], K-1 thresholds evenly
    spaced up to d_max."""
    levels = tuple(float(v) for v in np.linspace(0.0, 1.0, k))
    th = tuple(float(v) for v in np.linspace(d_max_m / (k - 1), d_max_m, k - 1))
    return cfg.with_safety(kind="staircase", levels=levels, thresholds_m=th, inflation=inflation)


def _train(data: Path, cfg: CellConfig, out: Path, horizon_s: float, layers: int | None = None,
           split: str | None = None):
    from runtime.learning.train import train_from_dataset

    return train_from_dataset(data, cfg, out, horizon_s=horizon_s, hidden_layers=layers,
                              split=split)


def _dataset(cfg: CellConfig, out: Path, minutes: float, seed: int) -> Path:
    if not (out / "samples.csv").exists():
        collect(cfg, minutes, out, seed=seed, progress=False)
    return out


def reproduce(out: Path, quick: bool = False) -> int:
    t_all = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    runs = 8 if quick else 100  # Table II
    runs_real = 8 if quick else 50  # Table III: 7 policies x 2 variants x 40 tasks per run
    minutes = 30.0 if quick else None
    report = ["# hrc-cell: the paper's tables on the simulated cells", ""]
    figures: dict = {}

    # ---------------------------------------------------------------- Table I
    sim = load_scenario("paper-sim")
    rows = []
    models_sim = {}
    for k in (3, 5, 10, 20):
        world = staircase_world(sim, k)
        data = _dataset(world, out / f"sim-k{k}" / "data", minutes or DATA_MINUTES["paper-sim"],
                        seed=k)
        res = _train(data, world, out / f"sim-k{k}" / "model", world.learning.horizon_s,
                     PAPER_LAYERS[k])
        models_sim[k] = out / f"sim-k{k}" / "model"
        blocked = _train(data, world, out / f"sim-k{k}" / "model-blocked",
                         world.learning.horizon_s, PAPER_LAYERS[k], split="blocked")
        rows.append((k, res.k, res.test_mse * 1e3, blocked.test_mse * 1e3, PAPER_MSE_E3[k],
                     PAPER_LAYERS[k]))
        print(f"Table I: K={k}: estimated K={res.k}, test MSE {res.test_mse * 1e3:.2f}e-3 "
              f"(blocked split {blocked.test_mse * 1e3:.2f}e-3)", flush=True)
    report += ["## Table I: learning results for different K (paper-sim)", "",
               "Test MSE with the paper's 80/20 split by sample, and with whole 60 s stretches "
               "held out (`--split blocked`): at 10 Hz a test sample's neighbours 0.1 s away "
               "are in the training set under the first, so it also measures interpolation.", "",
               "| K (world) | K estimated | test MSE x1e3 | blocked split x1e3 | paper MSE x1e3 "
               "| hidden layers |",
               "|---|---|---|---|---|---|"]
    report += [f"| {k} | {ke} | {m:.2f} | {b:.2f} | {p:.2f} | {hl} |"
               for k, ke, m, b, p, hl in rows]
    figures["table1"] = [{"k": k, "k_estimated": ke, "test_mse_x1e3": round(m, 3),
                          "test_mse_blocked_x1e3": round(b, 3), "paper_mse_x1e3": p}
                         for k, ke, m, b, p, _ in rows]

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

    # ---------------------------------------------------------------- Table III
    real = load_scenario("paper-real")
    data = _dataset(real, out / "real" / "data", minutes or DATA_MINUTES["paper-real"], seed=7)
    _train(data, real, out / "real" / "model-greedy", real.learning.horizon_s)
    _train(data, real, out / "real" / "model-mc", real.learning.mc_horizon_s)
    report += ["", "## Table III: paper-real, variants 1 and 2", ""]
    for v in (1, 2):
        cfg = real.with_variant(v)
        stats, table = run_evaluation(
            cfg, ["random", "round-robin", "reactive", "greedy", "monte-carlo",
                  "monte-carlo-fresh", "monte-carlo-ops", "oracle"],
            str(out / "real" / "model-greedy"), str(out / "real" / "model-mc"), runs_real, 1000,
            None, 0.05, json_path=str(out / f"table3_v{v}.json"),
            plot=str(out / f"table3_v{v}_scaling_hist.png"), paper=PAPER_REAL[v])
        print(table, flush=True)
        report += ["```", table, "```", ""]
        figures[f"table3_v{v}"] = {k: s.to_json() for k, s in stats.items()}
    elapsed = time.perf_counter() - t_all
    report += ["", f"Regenerated by `hrc-cell paper --out {out}`{' --quick' if quick else ''} "
               f"in {elapsed / 60:.1f} min; {runs} runs per policy in Table II, {runs_real} in "
               "Table III (Monte Carlo budget 0.05 s per decision)."]
    (out / "report.md").write_text("\n".join(report) + "\n")
    (out / "figures.json").write_text(json.dumps(figures, indent=2) + "\n")
    print(f"paper: report in {out / 'report.md'} ({elapsed / 60:.1f} min)")
    return 0

