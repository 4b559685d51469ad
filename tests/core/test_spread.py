"""`hrc-cell spread`: several data collections and trainings against the same operator runs."""

import json
import shutil
import subprocess
import sys

import pytest

from runtime.config import load_scenario
from runtime.experiments.spread import spread
from runtime.learning.model import ModelError

KW = dict(minutes=8.0, runs=2, seed=1000, tasks=5, workers=1)


def figures(trainings: list[dict]) -> list[dict]:
    """The trainings without the wall-clock time each evaluation took."""
    return [{**t, "policies": {p: {k: v for k, v in r.items() if k != "wall_s"}
                               for p, r in t["policies"].items()}} for t in trainings]


@pytest.fixture(scope="module")
def two_trainings(tmp_path_factory):
    out = tmp_path_factory.mktemp("spread")
    cfg = load_scenario("paper-real-calm")
    doc = spread(cfg, out, [1, 2], policies=["greedy"], log=lambda m: None, **KW)
    return cfg, out, doc


def test_each_seed_gets_its_own_data_and_model(two_trainings):
    _, out, doc = two_trainings
    assert [t["data_seed"] for t in doc["trainings"]] == [1, 2]
    assert all(8.0 <= t["data_min"] < 9.5 for t in doc["trainings"])  # to a task boundary
    for s in (1, 2):
        assert (out / f"data-{s}" / "samples.csv").stat().st_size > 0
        assert (out / f"model-{s}" / "model.json").exists()
    a, b = (json.loads((out / f"model-{s}" / "model.json").read_text()) for s in (1, 2))
    assert a["data"]["fingerprint"] != b["data"]["fingerprint"]
    assert json.loads((out / "spread-v1.json").read_text()) == json.loads(json.dumps(doc))


def test_ratios_and_oracle_share_follow_from_the_times(two_trainings):
    _, _, doc = two_trainings
    rnd = doc["random"]["exec_time_s_mean"]
    orc = doc["oracle"]["exec_time_s_mean"]
    assert orc < rnd and doc["random"]["selections"] == doc["oracle"]["selections"] == 10
    ratios = []
    for t in doc["trainings"]:
        g = t["policies"]["greedy"]
        assert g["selections"] == 10
        assert g["ratio_to_random"] == pytest.approx(g["exec_time_s_mean"] / rnd, abs=1e-4)
        assert g["oracle_gain_share"] == pytest.approx(
            (rnd - g["exec_time_s_mean"]) / (rnd - orc), abs=1e-4)
        ratios.append(g["ratio_to_random"])
    s = doc["summary"]["greedy"]
    assert s["ratio_to_random_min"] == min(ratios) and s["ratio_to_random_max"] == max(ratios)
    assert s["ratio_to_random_mean"] == pytest.approx(sum(ratios) / 2, abs=1e-4)
    assert s["trainings_at_target_ratio"] == sum(r <= 0.81 for r in ratios)


def test_a_second_call_reuses_data_and_models_and_gives_the_same_figures(two_trainings):
    cfg, out, doc = two_trainings
    stamps = {p: p.stat().st_mtime_ns for s in (1, 2)
              for p in (out / f"data-{s}" / "samples.csv", out / f"model-{s}" / "model.json")}
    said = []
    again = spread(cfg, out, [1, 2], policies=["greedy"], log=said.append, **KW)
    assert not any("not the" in m for m in said)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert figures(again["trainings"]) == figures(doc["trainings"])
    assert again["random"]["exec_time_s_mean"] == doc["random"]["exec_time_s_mean"]


def test_the_cli_prints_the_table_from_the_same_directory(two_trainings, tmp_path):
    _, out, doc = two_trainings
    js = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "spread", "--scenario",
                        "paper-real-calm", "--out", str(out),
                        "--data-seeds", "1,2", "--minutes", "8", "--runs", "2", "--tasks", "5",
                        "--workers", "1", "--json", str(js)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert figures(json.loads(js.read_text())["trainings"]) == figures(doc["trainings"])
    assert "greedy: x random mean" in r.stdout and "data seed" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "runtime.cli", "spread", "--out", str(out),
                          "--data-seeds", "1,x"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "--data-seeds" in bad.stderr


def test_data_collected_on_another_cell_is_refused_with_the_option(two_trainings):
    from runtime.dataset import DatasetError

    _, out, _ = two_trainings
    with pytest.raises(DatasetError, match="collected on the cell 'paper-real-calm'.*--scenario "
                                           "paper-real-calm"):
        spread(load_scenario("paper-real"), out, [1], policies=["greedy"], log=lambda m: None,
               **KW)


def test_reused_data_of_another_length_is_said(two_trainings):
    cfg, out, _ = two_trainings
    said = []
    spread(cfg, out, [1], policies=["greedy"], log=said.append, **{**KW, "minutes": 30.0})
    assert any(f"{out / 'data-1'} holds 8 min of data, not the 30 asked for" in m
               for m in said)


def test_a_model_from_other_data_is_refused_with_the_field(two_trainings, tmp_path):
    cfg, out, _ = two_trainings
    shutil.copytree(out / "data-1", tmp_path / "data-1")
    shutil.copytree(out / "model-2", tmp_path / "model-1")  # trained on seed 2's data
    with pytest.raises(ModelError, match=r"model-1/model.json: data.fingerprint"):
        spread(cfg, tmp_path, [1], policies=["greedy"], log=lambda m: None, **KW)


def test_a_model_trained_another_way_is_refused_with_the_field(two_trainings):
    from dataclasses import replace

    cfg, out, _ = two_trainings
    blocked = replace(cfg, learning=replace(cfg.learning, split="blocked"))
    with pytest.raises(ModelError, match=r"model-1/model.json: split.kind: 'random by sample'"):
        spread(blocked, out, [1], policies=["greedy"], log=lambda m: None, **KW)
    hl = cfg.learning.hidden_layers
    deeper = replace(cfg, learning=replace(cfg.learning, hidden_layers=hl + 1))
    with pytest.raises(ModelError, match=rf"model-1/model.json: hidden_layers: {hl}, where "
                                         rf"this spread trains with {hl + 1}"):
        spread(deeper, out, [1], policies=["greedy"], log=lambda m: None, **KW)
    grid = replace(cfg, learning=replace(cfg.learning, layer_grid=(hl, hl + 1)))
    with pytest.raises(ModelError, match=r"model-1/model.json: layer_search: \[\], where"):
        spread(grid, out, [1], policies=["greedy"], log=lambda m: None, **KW)


def test_bad_requests_are_refused(tmp_path):
    cfg = load_scenario("paper-real-calm")
    with pytest.raises(ValueError, match="random"):
        spread(cfg, tmp_path, [1], policies=["random"], log=lambda m: None, **KW)
    with pytest.raises(ValueError, match="repeat"):
        spread(cfg, tmp_path, [1, 1], policies=["greedy"], log=lambda m: None, **KW)
