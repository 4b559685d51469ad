"""The scenario suite on a tiny configuration, end to end, and the recommendation it ends
with (which policy for this cell, and whether a heuristic is as good)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from runtime.experiments.evaluation import PolicyStats, recommend
from runtime.experiments.suite import format_suite, run_suite


def _stats(per_run: dict[str, list[float]]) -> dict[str, PolicyStats]:
    out = {}
    for name, means in per_run.items():
        st = PolicyStats(name)
        for seed, m in enumerate(means):
            st.exec_times_s += [m] * 4
            st.run_means_s[seed] = m
        out[name] = st
    return out


def test_a_learned_policy_is_recommended_only_when_it_is_really_faster():
    faster = _stats({"random": [20, 21, 19, 20], "reactive": [18, 18.5, 17.5, 18],
                     "greedy": [15, 15.2, 14.9, 15.1], "oracle": [14, 14, 14, 14]})
    r = recommend(faster)
    assert r["best"] == "greedy" and r["best_learned"] == "greedy"
    assert r["best_heuristic"] == "reactive" and r["heuristic_as_good"] is False
    assert r["learned_vs_heuristic"] == pytest.approx(15.05 / 18.0, abs=1e-4)
    assert r["text"].startswith("best policy here: greedy")
    # the learned policy is ahead by less than the run-to-run noise: a tie, said plainly
    tie = _stats({"random": [20, 21, 19, 20], "reactive": [17, 19, 16, 18],
                  "greedy": [17.5, 18.2, 16.4, 17.5]})
    r = recommend(tie)
    assert r["heuristic_as_good"] is True and r["best"] == "reactive"
    assert "is as good as the best learned policy, greedy" in r["text"]
    assert "no data, no training needed" in r["text"]
    assert r["heuristic_faster"] is False
    # a heuristic faster by more than 2 standard errors is said to be faster, not "as good"
    worse = _stats({"random": [20, 21, 19, 20], "nearest-reactive": [15, 15.2, 14.9, 15.1],
                    "greedy": [17, 17.1, 16.9, 17.2]})
    r = recommend(worse)
    assert r["best"] == "nearest-reactive" and r["heuristic_faster"] is True
    assert "is faster than the best learned policy, greedy" in r["text"]
    # the oracle is never recommended (it needs the simulated future)
    assert recommend(_stats({"random": [20], "oracle": [10]}))["best"] == "random"


def test_the_suite_end_to_end_on_a_tiny_configuration(tmp_path):
    names = ["paper-real", "cyclic-line"]
    doc = run_suite(tmp_path, names, minutes=5.0, runs=2, tasks=4, variants=(1, 2),
                    max_epochs=5, log=lambda m: None)
    assert list(doc["scenarios"]) == names
    for name in names:
        e = doc["scenarios"][name]
        assert e["features"] == "motion" and e["target"] == "place_s"
        for v in ("v1", "v2"):
            s = e[v]
            assert set(s["policies"]) == {"random", "round-robin", "reactive", "nearest-reactive",
                                          "greedy-paper", "greedy", "monte-carlo-ops", "oracle"}
            assert s["best_learned"] in ("greedy-paper", "greedy", "monte-carlo-ops")
            best = s["policies"][s["best_learned"]]
            assert s["learned_vs_reactive"] == best["vs_reactive"]
            assert s["reactive_vs_random"] == s["policies"]["reactive"]["vs_random"]
            assert s["recommendation"]["text"].startswith("best policy here: ")
        assert (tmp_path / name / "model" / "model.json").exists()
        assert json.loads((tmp_path / name / "model-paper" / "model.json").read_text())[
            "feature_set"] == "paper"
    table = format_suite(doc)
    assert all(n in table for n in names) and "x reactive" in table
    assert json.loads((tmp_path / "suite.json").read_text())["scenarios"].keys() == set(names)
    # a second call reuses the data sets and models (only evaluates)
    stamp = (tmp_path / "paper-real" / "model" / "model.json").stat().st_mtime_ns
    run_suite(tmp_path, ["paper-real"], minutes=5.0, runs=1, tasks=2, variants=(1,),
              max_epochs=5, log=lambda m: None)
    assert (tmp_path / "paper-real" / "model" / "model.json").stat().st_mtime_ns == stamp


def test_suite_command_and_its_errors(tmp_path):
    py = [sys.executable, "-m", "runtime.cli", "suite", "--out", str(tmp_path)]
    out = subprocess.run(py + ["--scenarios", "paper-real", "--minutes", "4", "--runs", "1",
                               "--tasks", "3", "--variants", "1", "--max-epochs", "3"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "paper-real v1: best policy here:" in out.stdout
    assert (tmp_path / "suite.json").exists()
    bad = subprocess.run(py + ["--scenarios", "no-such-cell"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "'no-such-cell' is not a packaged scenario" in bad.stderr
    bad = subprocess.run(py + ["--variants", "3"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--variants: expected 1, 2 or 1,2" in bad.stderr
