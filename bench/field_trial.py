"""The field trial's error rates, measured on the simulated cell (runtime/fieldtrial/sim.py:
the same schedule and sequential test as `hrc-cell run --trial A,B`, on the episode loop).

    nice -n 10 .venv/bin/python bench/field_trial.py [--aa 200] [--ab 200] [--tie 100]
        [--workers 2] [--out out/bench-field-trial] [--smoke]

- A/A: the same policy in both arms (greedy on even seeds, reactive on odd ones) on the busy
  paper-real: a winner is a wrong verdict (target <= 5 % over >= 200 trials);
- A/B: greedy against reactive on the busy paper-real (greedy ~4.9 s per task faster in the
  evaluation): the right verdict is "A" (target >= 95 %), and the median number of tasks to it
  (target under 200);
- tie: greedy against reactive on paper-real-calm (16.49 s against 16.50 s in the
  evaluation): "equivalent" or no verdict is right, a winner is wrong (target: wrong <= 5 %);
- carry-over: on runs whose arm is drawn task by task, whether a task after the other arm is
  slower than after its own (greedy / reactive, busy paper-real), and the lag-1 correlation of
  exec times; the block length's evidence (runtime/fieldtrial/schedule.py).

Each trial runs with the station's defaults (runtime/fieldtrial/settings.py: margin 1 s,
alpha 0.05, task limit 200, blocks of 2) on its own operator seed. The greedy models are
trained here on 180 min of random data (seed 0) with runtime.jobs into ``--out`` (reused when
there). ``--smoke``: a few short trials (a check that it runs, not the figures).

- collect (issue 27 item 1, runtime/collect.py): ``--collect-policy`` (nearest-reactive)
  collecting 180 min with the exploration share ``--collect-explore`` (0.1) against itself
  without exploration: ``collect_cost_pct``, the exec time per task lost; and greedy trained
  on its data against greedy trained on the trials' 180 min of random data, on the same 20
  operator runs: ``collect_model_gain_vs_random_data_pct``, its gain over the heuristic in
  percent of the random-data model's (targets: <= 3 %, >= 95 %).

Every finished trial is kept in ``--out``/trials.jsonl, so a run cut short goes on where it
was. The last line of stdout is the JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.fieldtrial.sequential import TrialConfig  # noqa: E402
from runtime.fieldtrial.settings import TrialSettings  # noqa: E402
from runtime.fieldtrial.sim import carryover, run_trial  # noqa: E402
from runtime.jobs import CELL_MODEL, ensure_dataset, ensure_models  # noqa: E402

#: what the JSON holds also with --smoke (tests/bench runs every bench so)
SMOKE_KEYS = ("aa_trials", "aa_wrong_verdict_pct", "ab_trials", "ab_correct_verdict_pct",
              "ab_tasks_to_verdict_median", "tie_equivalent_pct", "collect_cost_pct",
              "collect_model_gain_vs_random_data_pct", "carryover", "wall_s")

_MODELS: dict = {}
_CFG: dict = {}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _cfg(name: str):
    if name not in _CFG:
        _CFG[name] = load_scenario(name)
    return _CFG[name]


def _model(scenario: str, path: str):
    if path not in _MODELS:
        from runtime.learning.model import SlowdownModel

        _MODELS[path] = SlowdownModel.load(path, _cfg(scenario))
    return _MODELS[path]


class _Maker:
    """Builds the arm's policy (picklable: a job for a worker process)."""

    def __init__(self, scenario: str, arms: tuple[str, str], model: str | None) -> None:
        self.scenario, self.arms, self.model = scenario, arms, model

    def __call__(self, cfg, er, arm: str, seed: int):
        from runtime.scheduling import make_policy

        name = self.arms[0] if arm == "A" else self.arms[1]
        model = _model(self.scenario, self.model) if name == "greedy" else None
        return make_policy(name, cfg, model=model, seed=seed + (0 if arm == "A" else 7919),
                           simulate=er.place_duration_s)


def _job(job: tuple) -> tuple:
    kind, scenario, arms, model, seed, tcfg = job
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    r = run_trial(_cfg(scenario), _Maker(scenario, arms, model), seed, tcfg)
    return kind, arms, seed, r.verdict, r.tasks, r.diff_s, r.lo_s, r.hi_s


def _keyed_job(job: tuple) -> tuple:
    return job, list(_job(job))


def _key(job: tuple) -> str:
    """Everything a trial's result depends on (the model by its file's fingerprint)."""
    parts = []
    for x in job:
        if isinstance(x, TrialConfig):
            x = asdict(x)
        elif isinstance(x, str) and x.endswith("model") and Path(x, "model.json").exists():
            x = hashlib.sha256(Path(x, "model.json").read_bytes()).hexdigest()[:16]
        parts.append(x)
    return json.dumps(parts, sort_keys=True, default=list)


def _read_cache(path: Path) -> dict:
    cache: dict = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:  # a line cut by a kill
                continue
            cache[row["key"]] = row["r"]
    return cache


def _carry(job: tuple) -> dict:
    scenario, arms, model, seeds, tasks = job
    return carryover(_cfg(scenario), _Maker(scenario, arms, model), seeds, tasks)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--aa", type=int, default=200)
    ap.add_argument("--ab", type=int, default=200)
    ap.add_argument("--tie", type=int, default=100)
    ap.add_argument("--carry-runs", type=int, default=8)
    ap.add_argument("--carry-tasks", type=int, default=200)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--out", default="out/bench-field-trial")
    ap.add_argument("--seed", type=int, default=0, help="offset of the trials' seeds")
    ap.add_argument("--collect-policy", default="nearest-reactive",
                    help="the heuristic that collects with an exploration share (none: skip "
                    "the collect figures)")
    ap.add_argument("--collect-explore", type=float, default=0.1,
                    help="its exploration share")
    ap.add_argument("--collect-runs", type=int, default=20,
                    help="evaluation runs (40 tasks each) of the two greedy models")
    ap.add_argument("--smoke", action="store_true")
    a = ap.parse_args()
    st = TrialSettings()
    tcfg = st.config()
    minutes = 180.0
    if a.smoke:
        a.aa, a.ab, a.tie, a.carry_runs, a.carry_tasks = 4, 2, 2, 1, 20
        a.collect_runs = 2
        tcfg = replace(tcfg, max_tasks=40, min_blocks=4)
        minutes = 5.0
        a.out = str(Path(a.out) / "smoke")
    t0 = time.perf_counter()
    out = Path(a.out)
    models = {}
    for name in ("paper-real", "paper-real-calm"):
        cfg = _cfg(name)
        data = ensure_dataset(cfg, out / name / "data", minutes, seed=0, log=log)
        models[name] = str(ensure_models(cfg, data, out / name, [CELL_MODEL], workers=1,
                                         log=log)[CELL_MODEL.name])
    jobs = []
    for i in range(a.ab):
        jobs.append(("ab", "paper-real", ("greedy", "reactive"), models["paper-real"],
                     a.seed + 2000 + i, tcfg))
    for i in range(a.aa):
        pol = "greedy" if i % 2 == 0 else "reactive"
        jobs.append(("aa", "paper-real", (pol, pol), models["paper-real"], a.seed + 1000 + i,
                     tcfg))
    for i in range(a.tie):
        jobs.append(("tie", "paper-real-calm", ("greedy", "reactive"),
                     models["paper-real-calm"], a.seed + 3000 + i, tcfg))
    carry_jobs = [("paper-real", ("greedy", "reactive"), models["paper-real"], [a.seed + 4000 + r],
                   a.carry_tasks) for r in range(a.carry_runs)]
    # every finished trial is kept in --out (trials.jsonl, keyed by everything it depends on),
    # so that a run cut short goes on where it was
    cache_path = out / "trials.jsonl"
    cache = _read_cache(cache_path)
    todo = [j for j in jobs if _key(j) not in cache]
    ctodo = [j for j in carry_jobs if _key(j) not in cache]
    log(f"{len(jobs)} trials ({len(todo)} to run), {len(carry_jobs)} carry-over runs "
        f"({len(ctodo)} to run), {a.workers} workers")
    with open(cache_path, "a") as f:
        def keep(job, r) -> None:
            cache[_key(job)] = r
            f.write(json.dumps({"key": _key(job), "r": r}) + "\n")
            f.flush()

        if a.workers > 1 and len(todo) + len(ctodo) > 1:
            with mp.get_context("fork").Pool(a.workers) as pool:
                for k, (job, r) in enumerate(pool.imap_unordered(_keyed_job, todo)):
                    keep(job, r)
                    if (k + 1) % 20 == 0:
                        log(f"{k + 1}/{len(todo)} trials ({time.perf_counter() - t0:.0f} s)")
                for job, r in zip(ctodo, pool.map(_carry, ctodo), strict=True):
                    keep(job, r)
        else:
            for job in todo:
                keep(job, _job(job))
            for job in ctodo:
                keep(job, _carry(job))
    results = [tuple(cache[_key(j)]) for j in jobs]
    carries = [cache[_key(j)] for j in carry_jobs]
    by = {k: [r for r in results if r[0] == k] for k in ("aa", "ab", "tie")}

    def pct(rows, pred) -> float | None:
        return round(100.0 * sum(1 for r in rows if pred(r)) / len(rows), 2) if rows else None

    ab_done = [r[4] for r in by["ab"] if r[3] == "A"]
    carry = _merge_carry(carries)
    collect_doc = {}
    if a.collect_policy != "none":
        collect_doc = collect_figures(out, a.collect_policy, a.collect_explore, minutes,
                                      a.collect_runs, a.workers)
    doc = {
        "aa_trials": len(by["aa"]),
        "aa_wrong_verdict_pct": pct(by["aa"], lambda r: r[3] in ("A", "B")),
        "aa_equivalent_pct": pct(by["aa"], lambda r: r[3] == "equivalent"),
        "aa_wrong_verdict_greedy_pct": pct([r for r in by["aa"] if r[1][0] == "greedy"],
                                           lambda r: r[3] in ("A", "B")),
        "aa_wrong_verdict_reactive_pct": pct([r for r in by["aa"] if r[1][0] == "reactive"],
                                             lambda r: r[3] in ("A", "B")),
        "ab_trials": len(by["ab"]),
        "ab_correct_verdict_pct": pct(by["ab"], lambda r: r[3] == "A"),
        "ab_wrong_verdict_pct": pct(by["ab"], lambda r: r[3] == "B"),
        "ab_tasks_to_verdict_median": (statistics.median(ab_done) if ab_done else None),
        "ab_diff_s_median": (round(statistics.median(r[5] for r in by["ab"]), 3)
                             if by["ab"] else None),
        "tie_trials": len(by["tie"]),
        "tie_equivalent_pct": pct(by["tie"], lambda r: r[3] == "equivalent"),
        "tie_undecided_pct": pct(by["tie"], lambda r: r[3] == "undecided"),
        "tie_wrong_winner_pct": pct(by["tie"], lambda r: r[3] in ("A", "B")),
        "tie_tasks_median": (statistics.median(r[4] for r in by["tie"]) if by["tie"] else None),
        **collect_doc,
        "carryover": carry,
        "settings": {"margin_s": tcfg.margin_s, "alpha": tcfg.alpha,
                     "max_tasks": tcfg.max_tasks, "block": tcfg.block,
                     "min_blocks": tcfg.min_blocks, "n_star": tcfg.n_star},
        "smoke": a.smoke,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(doc))


def collect_figures(out: Path, policy: str, explore: float, minutes: float, runs: int,
                    workers: int) -> dict:
    """Issue 27 item 1 on the busy paper-real: ``policy`` collecting ``minutes`` with the
    exploration share ``explore`` (runtime/collect.py), against the same policy without it
    (the production lost: exec time per task, in percent) and the greedy model trained on its
    data against the one trained on as much random data (the random data set and model of the
    trials), on the same operator runs: the gain over ``policy`` of the first in percent of
    the second's."""
    from runtime.collect import collect
    from runtime.dataset import read_events
    from runtime.experiments.evaluation import evaluate

    cfg = _cfg("paper-real")
    base = out / "paper-real"
    tag = f"collect-{policy}-{explore:g}"
    plain, expl = base / f"collect-{policy}-0" / "data", base / tag / "data"
    for d, eps in ((plain, 0.0), (expl, explore)):
        if not (d / "samples.csv").exists():
            log(f"collecting {minutes:g} min with {policy}, exploration {eps:g}, into {d}")
            collect(cfg, minutes, d, seed=0, progress=False, policy=policy, explore=eps)

    def mean_task_s(d: Path) -> float:
        ts = [e["exec_time_s"] for e in read_events(d) if e["kind"] == "task_end"]
        return sum(ts) / len(ts)

    t_plain, t_expl = mean_task_s(plain), mean_task_s(expl)
    m_expl = ensure_models(cfg, expl, base / tag, [CELL_MODEL], workers=1, log=log)
    models = {"rand": str(base / CELL_MODEL.name), "expl": str(m_expl[CELL_MODEL.name])}
    labels = ["greedy-random-data", f"greedy-{tag}-data", policy]
    stats = evaluate(cfg, labels, models, runs=runs, seed=5000, workers=workers,
                     model_for={labels[0]: "rand", labels[1]: "expl"},
                     aliases={labels[0]: "greedy", labels[1]: "greedy"})
    t = {k: stats[k].to_json()["exec_time_s_mean"] for k in labels}
    gain_rand, gain_expl = t[policy] - t[labels[0]], t[policy] - t[labels[1]]
    return {
        "collect_cost_pct": round(100.0 * (t_expl - t_plain) / t_plain, 2),
        "collect_model_gain_vs_random_data_pct": (round(100.0 * gain_expl / gain_rand, 1)
                                                  if gain_rand > 0 else None),
        "collect": {"policy": policy, "explore": explore, "minutes": minutes,
                    "collect_exec_time_s": round(t_expl, 3),
                    "heuristic_exec_time_s": round(t_plain, 3),
                    "eval_runs": runs, "eval_exec_time_s": t},
    }


def _merge_carry(carries: list[dict]) -> dict:
    """Per-run carry-over figures pooled (means; standard errors combined over runs)."""
    if not carries:
        return {}
    out: dict = {"runs": sum(c["runs"] for c in carries),
                 "tasks_per_run": carries[0]["tasks_per_run"]}
    for key in carries[0]:
        if key in ("runs", "tasks_per_run"):
            continue
        vals = [c[key] for c in carries if c[key] is not None]
        if not vals:
            out[key] = None
        elif key.endswith("_se_s"):
            out[key] = round((sum(v * v for v in vals) ** 0.5) / len(vals), 3)
        else:
            out[key] = round(sum(vals) / len(vals), 3)
    return out


if __name__ == "__main__":
    main()
