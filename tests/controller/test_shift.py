"""A full shift on the simulated cell in virtual time: collect (random policy) -> train on
what the controller recorded -> execute with greedy, a model swapped in while the cell runs,
and Monte Carlo planning during the pick."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from runtime.controller.audit import expected_samples
from runtime.dataset import load_dataset, read_events

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _small(cfg):
    """Training set-up small enough for a test (the pipeline is the same)."""
    return replace(cfg, learning=replace(cfg.learning, max_epochs=12, hidden_layers=2,
                                         patience=4))


@pytest.mark.timeout(400)
def test_collect_train_execute(make_session, cfg, tmp_path):
    from runtime.learning.model import SlowdownModel
    from runtime.learning.train import train_from_dataset

    # --- collect: 120 tasks with the random policy
    s = make_session(max_tasks=120, autostart=True, seed=3)
    ctl = s.controller
    res = s.run()
    assert res.final_state == "stopped" and ctl.tasks_done == 120 and ctl.fault_reason is None
    s.close()
    ev = read_events(s.out)
    assert len([e for e in ev if e["kind"] == "task_end"]) == 120
    ds = load_dataset(s.out)
    assert len(ds) == ctl.samples == expected_samples(ev, ctl.tick_s, ctl.sample_every)
    assert set(np.unique(ds.h_op)) == set(range(len(cfg.human.areas)))

    # --- train on the recording; again from the same files: the same model
    small = _small(cfg)
    m1, m2 = tmp_path / "m1", tmp_path / "m2"
    r1 = train_from_dataset(s.out, small, m1, seed=0)
    r2 = train_from_dataset(s.out, small, m2, seed=0)
    a, b = SlowdownModel.load(m1, cfg), SlowdownModel.load(m2, cfg)
    assert a.meta["data"]["fingerprint"] == ds.fingerprint() == b.meta["data"]["fingerprint"]
    X = np.random.default_rng(0).normal(0.0, 0.5, (64, 12)).astype(np.float32)
    assert np.array_equal(a.predict(X), b.predict(X))
    assert r1.test_mse == r2.test_mse
    # the goal table learned from the operator's button presses: each operation's mean
    # human position lies at its area
    for j, area in enumerate(cfg.human.areas):
        assert np.linalg.norm(a.goal_table.mu[j][:2] - np.array(area.position_m[:2])) < 0.2

    # --- execute with greedy on that model; swap in another model while the cell runs
    r3 = train_from_dataset(s.out, small, tmp_path / "m3", seed=1)
    assert r3.test_mse > 0
    e = make_session(max_tasks=30, autostart=True, seed=4, mode="execute", policy="greedy",
                     model_dir=m1)
    ectl = e.controller
    while not (ectl.tasks_done == 10 and ectl.state == "picking"):
        ectl.clock.sleep_until(ectl.now_s + ectl.tick_s)
        ectl.tick()
    label = e.switch_policy("greedy", str(tmp_path / "m3"))
    assert "m3" in label
    e.run()
    assert ectl.tasks_done == 30 and ectl.fault_reason is None
    assert Path(ectl.model.path) == tmp_path / "m3"
    e.close()
    eev = read_events(e.out)
    dec = [d for d in eev if d["kind"] == "decision"]
    assert len(dec) == 30 and all(d["policy"] == "greedy" for d in dec)
    assert all(d["context_t_s"] == d["t_s"] for d in dec)  # greedy: at the end of the pick
    assert all(d["scores"] is not None and len(d["scores"]) == 4 for d in dec)
    assert all(d["box"] == int(np.nanargmax([np.nan if v is None else v for v in d["scores"]]))
               for d in dec)
    sw = [x for x in eev if x["kind"] == "policy_switched"]
    assert len(sw) == 1
    t_switch = sw[0]["t_s"]
    assert all(x["task"] >= 11 for x in dec if x["t_s"] > t_switch)
    assert len(load_dataset(e.out)) == ectl.samples


@pytest.mark.timeout(300)
def test_monte_carlo_plans_at_the_start_of_the_pick(make_session, cfg, tmp_path):
    from runtime.learning.train import train_from_dataset

    s = make_session(max_tasks=40, autostart=True, seed=5)
    s.run()
    s.close()
    train_from_dataset(s.out, _small(cfg), tmp_path / "m", seed=0)
    e = make_session(max_tasks=6, autostart=True, seed=6, mode="execute", policy="monte-carlo",
                     model_dir=tmp_path / "m", mc_budget_s=0.02)
    e.run()
    assert e.controller.tasks_done == 6 and e.controller.fault_reason is None
    e.close()
    ev = read_events(e.out)
    starts = {x["task"]: x["t_s"] for x in ev if x["kind"] == "task_start"}
    dec = [x for x in ev if x["kind"] == "decision"]
    assert len(dec) == 6
    # decided when the pick began (the pick's duration is masked time for the planner)
    assert all(d["context_t_s"] == starts[d["task"]] < d["t_s"] for d in dec)
    assert all(d["policy"] == "monte-carlo" and d["rollouts"] > 0 for d in dec)
    # the same model drives monte-carlo-ops: the controller passes the time in the operation
    o = make_session(max_tasks=4, autostart=True, seed=7, mode="execute",
                     policy="monte-carlo-ops", model_dir=tmp_path / "m", mc_budget_s=0.02)
    seen = []
    pol = o.controller._wrapped
    inner = pol.select

    def spy(ctx):
        seen.append(ctx.h_op_elapsed_s)
        return inner(ctx)

    pol.select = spy
    o.run()
    assert o.controller.tasks_done == 4 and o.controller.fault_reason is None
    o.close()
    assert len(seen) == 4 and any(e is not None and e >= 0 for e in seen)
    assert all(x["policy"] == "monte-carlo-ops" and x["rollouts"] > 0
               for x in read_events(o.out) if x["kind"] == "decision")


@pytest.mark.timeout(120)
def test_killing_the_run_loses_no_recorded_sample(tmp_path):
    """kill -9 of `hrc-cell run` mid-shift: every row written so far is readable."""
    out = tmp_path / "data"
    proc = subprocess.Popen(
        [sys.executable, "-m", "runtime.cli", "run", "--config", "paper-real-calm", "--out",
         str(out), "--tasks", "100000", "--pace", "50", "--no-web", "--no-status"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        samples = out / "samples.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if samples.exists() and samples.stat().st_size > 60_000:
                break
            time.sleep(0.05)
        rows_seen = samples.read_text().count("\n") - 1
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    ds = load_dataset(out)
    assert len(ds) >= rows_seen > 500
    assert np.allclose(np.diff(ds.t_s[ds.run == ds.run[0]]), 0.1, atol=1e-6)


@pytest.mark.timeout(120)
def test_the_run_command_end_to_end(tmp_path):
    out = tmp_path / "data"
    r = subprocess.run(
        [sys.executable, "-m", "runtime.cli", "run", "--config", "paper-real-calm", "--out",
         str(out), "--tasks", "14", "--no-web", "--variant", "2", "--summary-json",
         str(tmp_path / "summary.json")],
        cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["tasks"] == 14 and summary["state"] == "stopped"
    assert summary == json.loads((tmp_path / "summary.json").read_text())
    assert len(load_dataset(out)) == summary["samples"]
    assert "waiting_for_boxes" in r.stderr  # the status line showed the variant-2 wait
    bad = subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--config", "paper-real-calm",
                          "--mode", "execute", "--policy", "greedy", "--no-web"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "needs a trained model" in bad.stderr
