"""Collect a little data, train, and check that greedy beats random on seeded runs; the CLI
commands on the same path."""

import json
import subprocess
import sys

from runtime.config import load_scenario
from runtime.experiments.evaluation import evaluate
from runtime.learning.model import SlowdownModel


def test_greedy_beats_random_on_a_seeded_run(trained_model):
    model_dir, cfg = trained_model
    stats = evaluate(cfg, ["random", "greedy"], {"main": str(model_dir)}, runs=6, seed=2000,
                     tasks_per_run=15, workers=1)
    r = stats["random"].to_json()
    g = stats["greedy"].to_json()
    assert r["selections"] == g["selections"] == 90
    assert g["exec_time_s_mean"] < r["exec_time_s_mean"]
    assert g["scaling_mean"] > r["scaling_mean"]


def test_cli_collect_train_evaluate(tmp_path, trained_model):
    model_dir, _ = trained_model
    py = [sys.executable, "-m", "runtime.cli"]
    out = subprocess.run(py + ["collect", "--scenario", "paper-real-calm", "--minutes", "3",
                               "--out", str(tmp_path / "d")], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    n = int(out.stdout.split("collected ")[1].split()[0])
    assert 1800 <= n < 1800 + 600  # 3 min at 10 Hz, ending at a task boundary
    js = tmp_path / "e.json"
    out = subprocess.run(py + ["evaluate", "--scenario", "paper-real-calm", "--variant", "2",
                               "--model", str(model_dir), "--policies",
                               "random,round-robin,reactive,greedy,monte-carlo,oracle",
                               "--runs", "2", "--tasks", "6", "--mc-budget-s", "0.02",
                               "--json", str(js), "--plot", str(tmp_path / "h.png")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    doc = json.loads(js.read_text())
    assert set(doc["policies"]) == {"random", "round-robin", "reactive", "greedy",
                                    "monte-carlo", "oracle"}
    for v in doc["policies"].values():
        assert v["selections"] == 12 and 0 < v["scaling_mean"] <= 1
        assert v["exec_time_s_mean"] > 0 and v["exec_time_s_std"] >= 0
    assert "paper: exec" in out.stdout and (tmp_path / "h.png").stat().st_size > 1000


def test_evaluate_refuses_a_model_for_another_scenario(trained_model):
    import pytest

    from runtime.learning.model import ModelError

    model_dir, _ = trained_model
    with pytest.raises(ModelError, match="ops"):
        evaluate(load_scenario("paper-sim"), ["greedy"], {"main": str(model_dir)}, runs=1,
                 workers=1)


def test_the_method_does_not_need_a_staircase(tmp_path):
    """The same pipeline on a cell whose safety logic is a continuous speed-and-separation
    function: K comes out small, and greedy still beats random."""
    from runtime.collect import collect
    from runtime.learning.train import train_from_dataset

    cfg = load_scenario("paper-real-calm").with_safety(kind="ssm", d_stop_m=0.5, d_full_m=1.6,
                                                  reaction_time_s=0.3)
    collect(cfg, 60.0, tmp_path / "data", seed=4, progress=False)
    res = train_from_dataset(tmp_path / "data", cfg, tmp_path / "model", horizon_s=14.0)
    assert res.k <= 4
    stats = evaluate(cfg, ["random", "greedy"], {"main": str(tmp_path / "model")}, runs=6,
                     seed=3000, tasks_per_run=15, workers=1)
    assert (stats["greedy"].to_json()["exec_time_s_mean"]
            < stats["random"].to_json()["exec_time_s_mean"])


def test_cli_bad_input_is_one_line_naming_the_file_and_field(tmp_path, trained_model):
    model_dir, _ = trained_model
    py = [sys.executable, "-m", "runtime.cli"]

    def run(*args):
        return subprocess.run(py + list(args), capture_output=True, text=True, timeout=120)

    r = run("train", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "m"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"hrc-cell train: {tmp_path / 'nothing' / 'meta.json'}: (file): missing" in r.stderr
    r = run("evaluate", "--scenario", "paper-sim", "--model", str(model_dir), "--policies",
            "greedy", "--runs", "1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "hrc-cell evaluate: " in r.stderr and "model.json: ops:" in r.stderr
    r = run("evaluate", "--runs", "0")
    assert r.returncode == 2 and "--runs: must be above 0, not 0" in r.stderr
    r = run("collect", "--minutes", "-3", "--out", str(tmp_path / "d"))
    assert r.returncode == 2 and "--minutes: must be above 0, not -3" in r.stderr
    assert not (tmp_path / "d").exists()
    data = SlowdownModel.load(model_dir).meta["data"]["path"]
    for grid, why in (("5,5", "layer counts repeated: 5,5"), ("4,0", "must be above 0, not 0"),
                      ("4,x", "not a number: 'x'")):
        r = run("train", "--data", data, "--layer-grid", grid, "--out", str(tmp_path / "g"))
        assert r.returncode == 2 and f"--layer-grid: {why}" in r.stderr, r.stderr
    r = run("train", "--data", data, "--ema-decay", "1", "--out", str(tmp_path / "g"))
    assert r.returncode == 2 and "--ema-decay: expected a decay in [0, 1), got 1" in r.stderr
    assert not (tmp_path / "g").exists()


def test_on_the_busy_cell_the_learned_scheduler_beats_reactive(busy_model):
    """paper-real's busy operator: reactive (the box furthest from the operator now) is no
    better than random, greedy on the cell's model (motion inputs, place time) beats both."""
    model_dir, cfg = busy_model
    m = SlowdownModel.load(model_dir, cfg)
    assert m.feature_set == "motion" and m.target == "place_s"
    stats = evaluate(cfg, ["random", "reactive", "greedy"], {"main": str(model_dir)}, runs=6,
                     seed=2000, tasks_per_run=15, workers=1)
    t = {k: v.to_json()["exec_time_s_mean"] for k, v in stats.items()}
    assert t["reactive"] > 0.95 * t["random"]
    assert t["greedy"] < 0.9 * t["reactive"]
