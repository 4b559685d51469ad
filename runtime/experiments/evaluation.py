"""Policy evaluation on the simulated cell: `hrc-cell evaluate`.

Every policy runs the same ``runs`` seeded runs (the operator's behaviour does not depend on the
robot, so each policy faces exactly the same human: common random numbers, a fair comparison
with few runs). Per policy: the execution time per task (mean, std), the mean speed scaling over
all ticks of the tasks, and the number of selections. Runs are spread over worker processes.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.episode import EpisodeRunner
from runtime.recommend import EVALUATION_ONLY, recommendation
from runtime.scheduling import MODEL_POLICIES, make_policy

# The paper's numbers (Tables II and III), for the side-by-side table. greedy-paper is the
# paper's greedy (its 12 inputs, the mean s target); greedy in our tables is the cell's model.
PAPER_REAL = {
    1: {"random": (24.7, 6.6, 0.60), "round-robin": (26.8, 5.9, 0.55),
        "reactive": (24.5, 4.7, 0.60), "greedy-paper": (18.6, 1.7, 0.74),
        "monte-carlo": (20.3, 3.6, 0.72)},
    2: {"random": (24.9, 6.6, 0.59), "round-robin": (27.1, 6.6, 0.54),
        "reactive": (25.1, 5.5, 0.59), "greedy-paper": (20.2, 3.9, 0.68),
        "monte-carlo": (20.7, 3.9, 0.66)},
}
PAPER_SIM = {"greedy": (17.7, 2.1, 0.82), "greedy-inacc-1": (18.7, 3.2, 0.78),
             "greedy-inacc-2": (19.3, 2.7, 0.75), "random": (20.1, 3.1, 0.72)}
PAPER_MSE_E3 = {3: 3.22, 5: 3.03, 10: 4.07, 20: 5.45}
PAPER_LAYERS = {3: 5, 5: 5, 10: 6, 20: 6}

HIST_BINS = np.linspace(0.0, 1.0, 21)


@dataclass
class PolicyStats:
    name: str
    exec_times_s: list[float] = field(default_factory=list)
    s_hist: np.ndarray = field(default_factory=lambda: np.zeros(len(HIST_BINS) - 1))
    s_sum: float = 0.0
    s_n: int = 0
    selections: int = 0
    fallbacks: int = 0
    wall_s: float = 0.0
    run_means_s: dict[int, float] = field(default_factory=dict)  # run seed -> exec time/task

    def to_json(self) -> dict:
        ex = np.asarray(self.exec_times_s)
        return {
            "exec_time_s_mean": round(float(ex.mean()), 3) if ex.size else None,
            "exec_time_s_std": round(float(ex.std()), 3) if ex.size else None,
            "scaling_mean": round(self.s_sum / self.s_n, 4) if self.s_n else None,
            "selections": self.selections,
            "fallbacks": self.fallbacks,
            "wall_s": round(self.wall_s, 2),
        }


# ------------------------------------------------------------------ worker side
_MODELS: dict = {}


def _load_models(cfg, specs: dict[str, str]) -> dict:
    """The models of ``specs`` (key -> directory), checked against ``cfg``; cached per process
    by (directory, scenario source)."""
    from runtime.learning.model import SlowdownModel

    out = {}
    for key, path in specs.items():
        ck = (str(path), cfg.source, cfg.name)
        if ck not in _MODELS:
            _MODELS[ck] = SlowdownModel.load(path, cfg)
        out[key] = _MODELS[ck]
    return out


def _run_one(job: tuple) -> tuple:
    cfg, label, policy, model_key, run_seed, tasks, mc_budget_s, model_specs = job
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    model = _load_models(cfg, model_specs).get(model_key) if model_key else None

    def factory(er: EpisodeRunner):
        return make_policy(policy, cfg, model=model, seed=run_seed,
                           simulate=er.place_duration_s, mc_budget_s=mc_budget_s)

    t0 = time.perf_counter()
    er = EpisodeRunner(cfg, seed=run_seed, policy_factory=factory)
    res = er.run(tasks)
    s = np.asarray(res.s_samples)
    hist = np.histogram(s, HIST_BINS)[0]
    return (label, [t.exec_time_s for t in res.tasks], hist, float(s.sum()), int(s.size),
            len(res.tasks), sum(t.fallback is not None for t in res.tasks),
            time.perf_counter() - t0, run_seed)


def _run_batch(jobs: list[tuple]) -> list[tuple]:
    """A unit of work of the sweep engine: some runs of one policy, in order."""
    return [_run_one(j) for j in jobs]


#: runs per unit of work when the evaluation goes through the sweep engine
RUNS_PER_TASK = 5


def _jobs(cfg, policies: list[str], models: dict[str, str], runs: int, seed: int,
          tasks: int, mc_budget_s: float, model_for: dict[str, str],
          aliases: dict[str, str]) -> list[tuple]:
    jobs = []
    for label in policies:
        policy = aliases.get(label, label)
        key = model_for.get(label)
        if key is None and policy in MODEL_POLICIES + ("reactive",):
            key = "mc" if policy == "monte-carlo" and "mc" in models else "main"
            if key not in models:
                if policy != "reactive":
                    raise ValueError(f"policy {label!r} needs a model (--model DIR)")
                key = None
        # a run loads only the model it uses (a batch of random's runs needs none)
        specs = {key: models[key]} if key in models else {}
        for r in range(runs):
            jobs.append((cfg, label, policy, key, seed + r, tasks, mc_budget_s, specs))
    return jobs


def evaluation_tasks(cfg, policies: list[str], models: dict[str, str], runs: int = 20,
                     seed: int = 0, tasks_per_run: int | None = None, mc_budget_s: float = 0.1,
                     model_for: dict[str, str] | None = None,
                     aliases: dict[str, str] | None = None, prefix: str | None = None,
                     after: dict[str, tuple[str, ...]] | None = None,
                     runs_per_task: int = RUNS_PER_TASK) -> list:
    """The evaluation as units of work for :func:`runtime.sweep.run_tasks`: per policy label,
    batches of ``runs_per_task`` runs, keyed ``PREFIX/evaluate/LABEL/runs-FIRST-LAST`` (prefix:
    the cell's name). ``after``: model key -> the keys of the tasks that write that model
    (a batch runs after them). :func:`evaluation_stats` gathers the results."""
    from runtime.sweep import Task

    tasks = tasks_per_run or cfg.tasks_per_run
    jobs = _jobs(cfg, policies, models, runs, seed, tasks, mc_budget_s, dict(model_for or {}),
                 dict(aliases or {}))
    prefix = prefix or cfg.name
    out = []
    for label in dict.fromkeys(policies):
        mine = [j for j in jobs if j[1] == label]
        for i in range(0, len(mine), runs_per_task):
            b = mine[i:i + runs_per_task]
            key, specs = b[0][3], b[0][7]
            out.append(Task(f"{prefix}/evaluate/{label}/runs-{b[0][4]}-{b[-1][4]}", _run_batch,
                            (b,), after=tuple((after or {}).get(key, ())) if key else (),
                            inputs=tuple(str(Path(p) / "model.json") for p in specs.values())))
    return out


def evaluation_stats(policies: list[str], results: list[list[tuple]]) -> dict[str, PolicyStats]:
    """The PolicyStats of the batches' results, gathered in the runs' order (the same sums
    wherever and in whatever order the batches ran)."""
    stats = {p: PolicyStats(p) for p in policies}
    outs = [o for batch in results for o in batch]
    outs.sort(key=lambda o: (policies.index(o[0]), o[8]))
    for o in outs:
        _accumulate(stats, o)
    return stats


def evaluate(cfg, policies: list[str], models: dict[str, str], runs: int = 20, seed: int = 0,
             tasks_per_run: int | None = None, mc_budget_s: float = 0.1,
             workers: int | None = None, model_for: dict[str, str] | None = None,
             aliases: dict[str, str] | None = None,
             progress: bool = False,
             log: Callable[[str], None] | None = None,
             cluster: str = "local") -> dict[str, PolicyStats]:
    """Evaluate policies. ``policies`` are labels, each a policy name or, through ``aliases``,
    another label for one (to run greedy with several models). ``models`` maps a key to a model
    directory; ``model_for`` maps a label to the model key it uses (default: "mc" for
    monte-carlo when given, else "main"). ``progress``: a progress bar over the runs (a line
    every 10 s when stderr is not a terminal); ``log``: called with a line as each policy's
    last run is done (its exec time per task so far is final then). ``cluster``: where the
    runs go, in batches of runs (runtime/sweep.py: "local", the default, ``workers`` worker
    processes of this PC; or a Ray cluster); the results are the same either way."""
    tasks = tasks_per_run or cfg.tasks_per_run
    model_for = dict(model_for or {})
    aliases = dict(aliases or {})
    _load_models(cfg, models)  # a model that does not fit fails here, before any run
    workers = workers or min(2, os.cpu_count() or 1)
    from runtime.sweep import run_tasks

    ts = evaluation_tasks(cfg, policies, models, runs, seed, tasks_per_run, mc_budget_s,
                          model_for, aliases)
    left = {p: sum(t.key.split("/")[-2] == p for t in ts) for p in policies}
    got: dict[str, list] = {p: [] for p in policies}

    def done(key: str, out: list) -> None:
        label = key.split("/")[-2]
        got[label].append(out)
        left[label] -= 1
        if left[label] == 0 and log is not None:
            _log_policy(log, evaluation_stats([label], got[label])[label], runs, tasks)

    res = run_tasks(ts, cluster=cluster, workers=workers, label=f"evaluate {cfg.name}",
                    progress=progress, on_done=done)
    return evaluation_stats(policies, list(res.values()))


def _log_policy(log: Callable[[str], None], st: PolicyStats, runs: int, tasks: int) -> None:
    j = st.to_json()
    log(f"evaluate: {st.name}: {runs} runs x {tasks} tasks done, exec time per task "
        f"{j['exec_time_s_mean']:.1f} s, mean s {j['scaling_mean']:.2f}")


def _accumulate(stats: dict[str, PolicyStats], out: tuple) -> None:
    policy, ex, hist, s_sum, s_n, n_sel, n_fallback, wall, run_seed = out
    st = stats[policy]
    st.exec_times_s += ex
    if ex:
        st.run_means_s[run_seed] = float(np.mean(ex))
    st.s_hist = st.s_hist + hist
    st.s_sum += s_sum
    st.s_n += s_n
    st.selections += n_sel
    st.fallbacks += n_fallback
    st.wall_s += wall


def format_table(stats: dict[str, PolicyStats], paper: dict | None, title: str) -> str:
    lines = [title, f"{'policy':<16}{'exec time/task [s]':>22}{'scaling':>9}{'selections':>12}"
             f"{'   paper: exec [s]':>20}{'scaling':>9}"]
    for name, st in stats.items():
        j = st.to_json()
        ref = (paper or {}).get(name)
        ref_s = f"{ref[0]:>12.1f} ({ref[1]:.1f}){ref[2]:>9.2f}" if ref else f"{'-':>20}{'':>9}"
        lines.append(f"{name:<16}{j['exec_time_s_mean']:>14.1f} ({j['exec_time_s_std']:>4.1f}) "
                     f"{j['scaling_mean']:>8.2f}{j['selections']:>12d}{ref_s}")
    if "random" in stats:
        r = stats["random"].to_json()["exec_time_s_mean"]
        re_ = stats["reactive"].to_json()["exec_time_s_mean"] if "reactive" in stats else None
        parts = []
        o = stats.get("oracle")
        for name, st in stats.items():
            if name in ("random",):
                continue
            e = st.to_json()["exec_time_s_mean"]
            txt = f"{name} {e / r:.2f}x random"
            if re_ and name != "reactive":
                txt += f", {e / re_:.2f}x reactive"
            if o is not None and name != "oracle":
                oe = o.to_json()["exec_time_s_mean"]
                if r - oe > 1e-9:
                    txt += f" ({(r - e) / (r - oe) * 100:.0f}% of the oracle's gain)"
            parts.append(txt)
        lines.append("  " + "; ".join(parts))
    return "\n".join(lines)


def compare(stats: dict[str, PolicyStats], a: str, b: str) -> tuple[float, float]:
    """Paired comparison of two policies over the runs both did (each run is the same
    operator for every policy): (mean of a's exec time per task minus b's [s], its standard
    error [s])."""
    runs = sorted(set(stats[a].run_means_s) & set(stats[b].run_means_s))
    d = np.array([stats[a].run_means_s[r] - stats[b].run_means_s[r] for r in runs])
    if d.size == 0:
        return math.nan, math.nan
    se = float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else math.inf
    return float(d.mean()), se


def recommend(stats: dict[str, PolicyStats]) -> dict:
    """Which policy for this cell: the fastest one that can run on a real cell (not the oracle),
    and whether a heuristic (random, round-robin, reactive, nearest-reactive: no data, no
    training) is as good as the best learned policy, i.e. the learned one is not faster by more
    than 2 standard errors of the paired difference over the runs (and whether it is faster
    by more than 2). Returns {"best", "best_learned", "best_heuristic", "learned_vs_heuristic"
    (ratio of exec times), "margin_s", "margin_se_s", "heuristic_as_good", "heuristic_faster",
    "text"}."""
    mean = {k: v.to_json()["exec_time_s_mean"] for k, v in stats.items()
            if k not in EVALUATION_ONLY and v.exec_times_s}
    return recommendation(mean, lambda a, b: compare(stats, a, b), "", "no data, ",
                          " over the runs")


def write_json(stats: dict[str, PolicyStats], path: str | Path, extra: dict | None = None) -> None:
    doc = {"policies": {k: v.to_json() for k, v in stats.items()}}
    if extra:
        doc.update(extra)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc, indent=2) + "\n")


def histogram_png(stats: dict[str, PolicyStats], path: str | Path, title: str) -> None:
    """The paper's Fig. 8: distribution of s during execution, per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=120)
    centers = 0.5 * (HIST_BINS[1:] + HIST_BINS[:-1])
    width = (HIST_BINS[1] - HIST_BINS[0]) / (len(stats) + 1)
    for i, (name, st) in enumerate(stats.items()):
        tot = st.s_hist.sum()
        if tot:
            ax.bar(centers - 0.5 * (HIST_BINS[1] - HIST_BINS[0]) + (i + 0.5) * width,
                   st.s_hist / tot, width=width, label=name)
    ax.set_xlabel("speed scaling s")
    ax.set_ylabel("fraction of time")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def run_evaluation(cfg, policies: list[str], model: str | None, mc_model: str | None,
                   runs: int, seed: int, tasks: int | None, mc_budget_s: float,
                   workers: int | None = None, json_path: str | None = None,
                   plot: str | None = None, title: str | None = None,
                   model_for: dict | None = None, extra_models: dict | None = None,
                   paper: dict | None = None, aliases: dict | None = None) -> tuple[dict, str]:
    """`hrc-cell evaluate` and its callers (demo, paper): :func:`evaluate` with the progress
    on stderr, the paper-style table (beside the paper's figures for paper-real), the
    recommendation, and optionally the JSON and the histogram."""
    import sys

    models = dict(extra_models or {})
    if model:
        models["main"] = model
    if mc_model:
        models["mc"] = mc_model
    stats = evaluate(cfg, policies, models, runs=runs, seed=seed, tasks_per_run=tasks,
                     mc_budget_s=mc_budget_s, workers=workers, model_for=model_for,
                     aliases=aliases, progress=True,
                     log=lambda m: print(m, file=sys.stderr, flush=True))
    title = title or (f"{cfg.name}, variant {cfg.variant}: {runs} runs x "
                      f"{tasks or cfg.tasks_per_run} tasks, seed {seed}")
    ref = paper if paper is not None else (PAPER_REAL.get(cfg.variant)
                                           if cfg.name == "paper-real" else None)
    table = format_table(stats, ref, title)
    rec = recommend(stats)
    if rec["text"]:
        table += "\n" + rec["text"]
    if json_path:
        write_json(stats, json_path, {"scenario": cfg.name, "variant": cfg.variant,
                                      "runs": runs, "seed": seed, "mc_budget_s": mc_budget_s,
                                      "models": models, "recommendation": rec})
    if plot:
        histogram_png(stats, plot, title)
    return stats, table
