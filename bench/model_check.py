"""The model-fit monitor in operation (runtime/learning/monitor.py): false alarms on the cell
the model was trained for, and how many tasks it takes to notice that the cell changed.

    .venv/bin/python bench/model_check.py [--scenario paper-real|paper-sim] [--model DIR]
                                          [--tasks 200] [--smoke]

Without ``--model`` it collects 240 min of the scenario's data (seed 7; on paper-real the data
set of `make paper`) and trains greedy's model first. Then greedy runs on the simulated cell
with the station's default monitor (60 checks, 5x the test MSE): ``--tasks`` tasks on each of
three operator seeds on the unchanged cell, and on each of two changes of the safety function
made after 70 tasks (the first full window; the staircase's thresholds x1.5; every threshold 0.5 m
further out), 100 tasks after the change. Last line of stdout:
{"scenario": ..., "in_cell_false_alarms": ..., "in_cell_ratio_max": ..., "changed_detected": ...,
 "changed_detect_delay_tasks_max": ..., "changed_ratio_after_window_min": ...,
 "changed_warning_cleared": ..., ...}
(ratios: the mean squared error of the last 60 checks over the model's test MSE).
``--smoke`` (tests/bench: the code path, not the figures): 10 min of data, 3 epochs, a window
of 5 checks, 12 tasks per operator seed, the changes after 7 tasks and 8 tasks after them.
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

from runtime.backends import make_backend  # noqa: E402
from runtime.config import load_scenario  # noqa: E402
from runtime.controller.session import open_session  # noqa: E402
from runtime.controller.settings import StationConfig  # noqa: E402
from runtime.jobs import ensure_dataset  # noqa: E402
from runtime.learning.train import train_from_dataset  # noqa: E402
from sim_backends.safety import make_safety  # noqa: E402

CHANGE_AFTER_TASKS = 70  # after the first full window (60 checks)
SMOKE_KEYS = ("in_cell_tasks", "in_cell_false_alarms", "in_cell_ratio_max", "changed_detected",
              "changed_cases", "changed_detect_delay_tasks", "changed_ratio_after_window_min",
              "changed_warning_cleared", "sim_runs_s")


def _run(cfg, model: Path, out: Path, tasks: int, seed: int, change=None,
         station: StationConfig | None = None, change_after: int = CHANGE_AFTER_TASKS) -> dict:
    be = make_backend("sim", cfg, station, seed=seed, web=False, keyboard=False)
    s = open_session(cfg, station, backend=be, mode="execute", policy="greedy",
                     model_dir=model, out=out, max_tasks=tasks, seed=seed, web=False,
                     keyboard=False, autostart=True)
    ctl, changed = s.controller, []
    window = s.station.controller.model_check_window

    def on_tick() -> None:
        if change is not None and not changed and ctl.tasks_done >= change_after:
            be.sim.safety = make_safety(change)
            changed.append(ctl.now_s)

    try:
        s.run(on_tick=on_tick)
    finally:
        s.close()
    ev = [json.loads(v) for v in (out / "events.jsonl").read_text().splitlines()]
    checks = [e for e in ev if e["kind"] == "model_check"]
    full = [e["ratio"] for i, e in enumerate(checks) if i + 1 >= window]
    drift = [e["t_s"] for e in ev if e["kind"] == "model_drift"]
    ends = [e["t_s"] for e in ev if e["kind"] == "task_end"]
    clears = sum(e["kind"] == "model_fits_again" for e in ev)
    res = {"checks": len(checks), "ratio_max": max(full, default=None), "alarms": len(drift),
           "clears": clears}
    if change is not None:
        t0 = changed[0]
        res["false_alarms"] = sum(t <= t0 for t in drift)
        hit = next((t for t in drift if t > t0), None)
        res["delay_tasks"] = None if hit is None else sum(t0 < t <= hit for t in ends)
        # windows made only of checks decided after the change
        post = [i for i, e in enumerate(checks) if e["decision_t_s"] > t0]
        res["ratio_after_window_min"] = (min(checks[i]["ratio"] for i in post[window - 1:])
                                         if len(post) >= window else None)
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper-real")
    ap.add_argument("--model", help="greedy's model (default: collect and train one)")
    ap.add_argument("--tasks", type=int, default=200)
    ap.add_argument("--smoke", action="store_true", help="10 min of data, 3 epochs, a window "
                    "of 5 checks, 12 tasks per seed, changes after 7 tasks")
    args = ap.parse_args()
    cfg = load_scenario(args.scenario)
    station, minutes, change_after, after = StationConfig(), 240.0, CHANGE_AFTER_TASKS, 100
    if args.smoke:
        args.tasks, minutes, change_after, after = 12, 10.0, 7, 8
        cfg = replace(cfg, learning=replace(cfg.learning, max_epochs=3))
        station = replace(station, controller=replace(station.controller,
                                                      model_check_window=5))
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        model = Path(args.model) if args.model else None
        if model is None:
            ensure_dataset(cfg, tmp / "data", minutes, seed=7)
            model = tmp / "model"
            train_from_dataset(tmp / "data", cfg, model)
        t0 = time.perf_counter()
        same = [_run(cfg, model, tmp / f"same-{k}", args.tasks, k, station=station)
                for k in (1, 2, 3)]
        out = tuple(t + 0.5 for t in cfg.safety.thresholds_m)
        changes = {"thresholds_x1.5": cfg.with_safety(inflation=1.5).safety,
                   "thresholds_plus_0.5m": cfg.with_safety(thresholds_m=out).safety}
        changed = {name: _run(cfg, model, tmp / f"chg-{name}", change_after + after, 1,
                             change=c, station=station, change_after=change_after)
                   for name, c in changes.items()}
        wall = time.perf_counter() - t0
    delays = [r["delay_tasks"] for r in changed.values()]
    print(json.dumps({
        "scenario": cfg.name,
        "in_cell_tasks": args.tasks * len(same),
        "in_cell_false_alarms": sum(r["alarms"] for r in same)
        + sum(r["false_alarms"] for r in changed.values()),
        "in_cell_ratio_max": round(float(max(r["ratio_max"] for r in same)), 2),
        "in_cell_ratio_max_per_seed": [r["ratio_max"] for r in same],
        "changed_detected": sum(d is not None for d in delays),
        "changed_cases": len(delays),
        "changed_detect_delay_tasks_max": None if None in delays else int(np.max(delays)),
        "changed_detect_delay_tasks": {k: r["delay_tasks"] for k, r in changed.items()},
        "changed_ratio_after_window_min": {k: r["ratio_after_window_min"]
                                           for k, r in changed.items()},
        # a warning that went away again while the cell stayed changed
        "changed_warning_cleared": {k: r["clears"] for k, r in changed.items()},
        "sim_runs_s": round(wall, 1), "total_s": round(time.perf_counter() - t_all, 1),
    }))


if __name__ == "__main__":
    main()
