"""Policy evaluation on the simulated cell: `hrc-cell evaluate`.

Every policy runs the same ``runs`` seeded runs (the operator's behaviour does not depend on the
robot, so each policy faces exactly the same human: common random numbers, a fair comparison
with few runs). Per policy: the execution time per task (mean, std), the mean speed scaling over
all ticks of the tasks, and the number of selections. Runs are spread over worker processes.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.episode import EpisodeRunner
from runtime.scheduling import make_policy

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


def evaluate(cfg, policies: list[str], models: dict[str, str], runs: int = 20, seed: int = 0,
             tasks_per_run: int | None = None, mc_budget_s: float = 0.1,
             workers: int | None = None, model_for: dict[str, str] | None = None,
             aliases: dict[str, str] | None = None,
             progress: bool = False,
             log: Callable[[str], None] | None = None) -> dict[str, PolicyStats]:
    """Evaluate policies. ``policies`` are labels, each a policy name or, through ``aliases``,
    another label for one (to run greedy with several models). ``models`` maps a key to a model
    directory; ``model_for`` maps a label to the model key it uses (default: "mc" for
    monte-carlo when given, else "main"). ``progress``: a progress bar over the runs (a line
    every 10 s when stderr is not a terminal); ``log``: called with a line as each policy's
    last run is done (its exec time per task so far is final then)."""
    tasks = tasks_per_run or cfg.tasks_per_run
    model_for = dict(model_for or {})
    aliases = dict(aliases or {})
    jobs = []
    for label in policies:
        policy = aliases.get(label, label)
        key = model_for.get(label)
        if key is None and policy in ("greedy", "monte-carlo", "monte-carlo-fresh",
                                      "monte-carlo-ops", "reactive"):
            key = "mc" if policy == "monte-carlo" and "mc" in models else "main"
            if key not in models:
                if policy != "reactive":
                    raise ValueError(f"policy {label!r} needs a model (--model DIR)")
                key = None
        for r in range(runs):
            jobs.append((cfg, label, policy, key, seed + r, tasks, mc_budget_s, models))
    _load_models(cfg, models)  # a model that does not fit fails here, before any run
    stats = {p: PolicyStats(p) for p in policies}
    workers = workers or min(2, os.cpu_count() or 1)
    bar = None
    if progress:
        from runtime.progress import progress_bar

        bar = progress_bar(len(jobs), "evaluate", "run")
    left = {p: runs for p in policies}

    def take(out: tuple) -> None:
        _accumulate(stats, out)
        if bar is not None:
            bar.update(1)
        left[out[0]] -= 1
        if left[out[0]] == 0 and log is not None:
            j = stats[out[0]].to_json()
            log(f"evaluate: {out[0]}: {runs} runs x {tasks} tasks done, exec time per task "
                f"{j['exec_time_s_mean']:.1f} s, mean s {j['scaling_mean']:.2f}")

    if workers > 1 and len(jobs) > 1:
        ctx = mp.get_context("fork")
        with ctx.Pool(workers) as pool:
            for out in pool.imap_unordered(_run_one, jobs):
                take(out)
    else:
        for job in jobs:
            take(_run_one(job))
    if bar is not None:
        bar.close()
    return stats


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


HEURISTICS = ("random", "round-robin", "reactive")
EVALUATION_ONLY = ("oracle",)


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
    and whether a heuristic (random, round-robin, reactive: no data, no training) is as good as
    the best learned policy, i.e. the learned one is not faster by more than 2 standard errors
    of the paired difference over the runs. Returns {"best", "best_learned", "best_heuristic",
    "learned_vs_heuristic" (ratio of exec times), "margin_s", "margin_se_s", "heuristic_as_good",
    "text"}."""
    mean = {k: v.to_json()["exec_time_s_mean"] for k, v in stats.items()
            if k not in EVALUATION_ONLY and v.exec_times_s}
    heur = {k: v for k, v in mean.items() if k in HEURISTICS}
    learned = {k: v for k, v in mean.items() if k not in HEURISTICS}
    best = min(mean, key=mean.get) if mean else None
    out = {"best": best, "best_learned": None, "best_heuristic": None,
           "learned_vs_heuristic": None, "margin_s": None, "margin_se_s": None,
           "heuristic_as_good": None, "text": ""}
    if not heur or not learned:
        out["text"] = f"best policy here: {best}" if best else ""
        return out
    bl, bh = min(learned, key=learned.get), min(heur, key=heur.get)
    diff, se = compare(stats, bh, bl)  # > 0: the learned policy is faster
    as_good = not (diff > 2.0 * se)
    out.update(best_learned=bl, best_heuristic=bh,
               learned_vs_heuristic=round(learned[bl] / heur[bh], 4),
               margin_s=round(diff, 3), margin_se_s=round(se, 3), heuristic_as_good=as_good)
    if as_good:
        out["best"] = bh
        out["text"] = (f"best policy here: {bh} (no data, no training needed). The heuristic "
                       f"{bh} is as good as the best learned policy, {bl}: {heur[bh]:.2f} s "
                       f"against {learned[bl]:.2f} s per task, a difference of "
                       f"{diff:+.2f} s (standard error {se:.2f} s over the runs).")
    else:
        out["best"] = bl
        out["text"] = (f"best policy here: {bl}, {learned[bl]:.2f} s per task against "
                       f"{heur[bh]:.2f} s for the best heuristic, {bh}: "
                       f"{learned[bl] / heur[bh]:.2f}x its time ({diff:.2f} s per task faster, "
                       f"standard error {se:.2f} s over the runs).")
    return out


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
