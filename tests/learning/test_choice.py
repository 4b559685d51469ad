"""The model chosen per cell from its own data (runtime/learning/choice.py): its criterion ranks
decisions, not the MSE; end to end on a tiny collection of a generated cell."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime.config import load_scenario
from runtime.learning.choice import (
    Candidate,
    ChoiceError,
    judge,
    split_holdout,
    train_for_cell,
)
from runtime.ope import LoggedDecision
from runtime.scheduling.base import GoalTable

CFG = load_scenario("paper-real")
GOALS = CFG.action_goals()
PICK = np.asarray(CFG.robot.pick_position_m, dtype=float)


def true_place_s(x_h: np.ndarray) -> np.ndarray:
    """The made-up cell: a place takes 10 s, 13 s into a box within 0.8 m of the operator."""
    d = np.linalg.norm(GOALS - x_h, axis=1)
    return 10.0 + 3.0 * (d < 0.8)


class MadeUpModel:
    """A place-time model of the paper's inputs whose prediction is a function of (x_h, g_r)."""

    feature_set = "paper"
    target = "place_s"

    def __init__(self, f, val_mse: float) -> None:
        self.f = f
        mu = np.array([a.position_m for a in CFG.human.areas], dtype=float)
        self.goal_table = GoalTable(tuple(a.name for a in CFG.human.areas), mu,
                                    np.full(len(mu), 0.1))
        self.meta = {"val_mse": val_mse, "test_mse": val_mse, "feature_set": "paper"}

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.array([self.f(x[3:6], x[6:9]) for x in np.asarray(X, dtype=float)])

    def score(self, pred: np.ndarray) -> np.ndarray:
        return -pred


def made_up_log(seed: int, runs: int = 10, tasks: int = 40) -> list[LoggedDecision]:
    """A random collection of variant 1: each box with probability 1/4."""
    rng = np.random.default_rng(seed)
    mu = np.array([a.position_m for a in CFG.human.areas], dtype=float)
    out = []
    for r in range(runs):
        for k in range(tasks):
            op = int(rng.integers(len(mu)))
            x_h = mu[op] + np.r_[rng.normal(0, 0.1, 2), 0.0]
            box = int(rng.integers(len(GOALS)))
            out.append(LoggedDecision(
                run=r, task=k, t_s=16.0 * k, available=[0, 1, 2, 3], box=box,
                probabilities=[0.25] * 4, policy="random", explore_epsilon=0.0,
                x_r=PICK + [0, 0, 0.15], x_h=x_h, h_op=op, h_op_elapsed_s=5.0, v_h=None,
                fill=np.zeros(4, dtype=int), capacity=np.full(4, 3), pick_s=5.0,
                place_s=float(true_place_s(x_h)[box] + rng.normal(0, 0.5))))
    return out


def test_the_choice_ranks_decisions_where_the_mse_would_choose_the_other_model():
    dec = made_up_log(seed=4)
    mean = float(np.mean([d.place_s for d in dec]))
    # "flat": the mean for every box (a low MSE) with a tie-break towards the operator's box:
    # its ranking is wrong; "offset": the truth plus 5 s (an MSE of 25 s^2), its ranking right
    flat = MadeUpModel(lambda xh, gr: mean + 0.01 * np.linalg.norm(gr - xh), val_mse=2.0)
    offset = MadeUpModel(lambda xh, gr: 10.0 + 3.0 * (np.linalg.norm(gr - xh) < 0.8) + 5.0,
                         val_mse=25.0)
    mse = {"flat": np.mean([(flat.predict(np.r_[d.x_r, d.x_h, GOALS[d.box], d.x_h][None])[0]
                             - d.place_s) ** 2 for d in dec]),
           "offset": np.mean([(offset.predict(np.r_[d.x_r, d.x_h, GOALS[d.box], d.x_h][None])[0]
                               - d.place_s) ** 2 for d in dec])}
    assert mse["flat"] < mse["offset"]  # the MSE prefers flat
    cands = [Candidate("flat", "paper", "place_s"), Candidate("offset", "paper", "place_s")]
    best, report = judge(dec, cands, {"flat": flat, "offset": offset}, CFG, 10.0)
    assert best.name == "offset"
    rows = report["candidates"]
    # the truth of each: offset avoids the slow boxes, flat takes the box nearest the operator
    t = np.array([true_place_s(d.x_h) for d in dec])
    near = np.array([np.linalg.norm(GOALS - d.x_h, axis=1).argmin() for d in dec])
    truth = {"offset": t.min(axis=1).mean(), "flat": t[np.arange(len(dec)), near].mean()}
    assert truth["flat"] > truth["offset"] + 1.0
    for k in truth:
        assert abs(rows[k]["place_s"] - truth[k]) < 3 * rows[k]["se_s"] + 1e-9
    assert rows["flat"]["diff_vs_chosen_s"] > 4 * rows["flat"]["diff_se_s"]
    assert "offset" in report["why"] and report["decisions"] == len(dec)
    # the heuristics are judged on the same decisions: reactive avoids the operator too
    assert report["heuristics"]["reactive"]["place_s"] < truth["flat"] - 1.0


def test_the_held_out_part_is_whole_runs_or_each_runs_last_quarter():
    from runtime.dataset import Dataset

    def ds(runs: list[int]) -> Dataset:
        n = len(runs)
        z = np.zeros((n, 3))
        return Dataset(None, {"dt_s": 0.1}, np.array(runs), np.tile(np.arange(100) * 0.1,
                                                                  n // 100), z, z, z,
                       np.zeros(n, dtype=int), np.ones(n))

    many = ds(sum(([r] * 100 for r in range(8)), []))
    train, cut = split_holdout(many, 0.25)
    assert sorted(cut) == [6, 7] and not train[many.run >= 6].any() and train[many.run < 6].all()
    one = ds([0] * 100)
    train, cut = split_holdout(one, 0.25)
    assert cut[0] == pytest.approx(0.75 * 9.9) and train.sum() == 75


@pytest.mark.slow
def test_train_chooses_the_model_of_a_generated_cell_from_its_data(tmp_path):
    from runtime.cellgen import generated_config
    from runtime.collect import collect
    from runtime.learning.model import SlowdownModel

    cfg = generated_config(3)
    assert cfg.learning.features == "auto" and cfg.learning.target == "auto"
    collect(cfg, 90.0, tmp_path / "data", seed=1, progress=False)
    with pytest.raises(ChoiceError, match="hidden_layers"):
        train_for_cell(tmp_path / "data", cfg, tmp_path / "m0", hidden_layers=3)
    res = train_for_cell(tmp_path / "data", cfg, tmp_path / "model", workers=1, max_epochs=3)
    meta = json.loads((tmp_path / "model" / "model.json").read_text())
    ch = meta["choice"]
    assert set(ch["candidates"]) == {"motion-place", "paper-mean", "motion-place-L3",
                                     "ops-place"}
    chosen = ch["candidates"][ch["chosen"]]
    assert (meta["feature_set"], meta["target"]) == (chosen["features"], chosen["target"])
    assert meta["hidden_layers"] == chosen["hidden_layers"]
    assert ch["decisions"] >= 30 and ch["chosen"] in ch["why"]
    # the chosen candidate has the shortest estimated place time of all
    assert chosen["place_s"] == min(c["place_s"] for c in ch["candidates"].values())
    m = SlowdownModel.load(tmp_path / "model", cfg)
    assert m.feature_set == res.model.feature_set


@pytest.mark.slow
def test_without_decision_records_the_validation_mse_chooses_and_says_so(tmp_path):
    from runtime.cellgen import generated_config
    from runtime.collect import collect
    from runtime.dataset import EVENTS

    cfg = generated_config(3)
    collect(cfg, 45.0, tmp_path / "data", seed=1, progress=False)
    ev = tmp_path / "data" / EVENTS
    ev.write_text("".join(line + "\n" for line in ev.read_text().splitlines()
                          if '"decision"' not in line))
    notes = []
    train_for_cell(tmp_path / "data", cfg, tmp_path / "model", workers=1, max_epochs=2,
                   log=notes.append)
    ch = json.loads((tmp_path / "model" / "model.json").read_text())["choice"]
    assert ch["method"].startswith("validation MSE")
    assert "no decision records" in ch["why"] and any("no decision records" in n for n in notes)
    timed = {k: v["val_mse"] for k, v in ch["candidates"].items() if v["target"] == "place_s"}
    assert ch["chosen"] == min(timed, key=timed.get)
