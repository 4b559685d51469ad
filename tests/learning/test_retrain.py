"""Retraining in a separate process: the data it selects, a worse candidate kept as rejected,
and a process that is killed, crashes or is given another cell's data leaving the running
model, the registry and the recorded data as they were, and reported."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from runtime.dataset import Dataset, load_dataset
from runtime.learning.learner import settle_job, start_job
from runtime.learning.registry import Registry, RegistryError
from runtime.learning.selection import RetrainError, describe_same_cell, same_cell, select_data
from runtime.learning.validation import improvement_z, ranking_mse
from runtime.scheduling.base import GoalTable

# a bound on hanging (the retraining processes and the trained model of the fixture take
# minutes on a loaded machine), not a speed check
pytestmark = pytest.mark.timeout(1200)


def test_the_held_out_minutes_are_the_latest_and_older_data_are_drawn_in_blocks(cell_model):
    _, data, _ = cell_model
    ds = load_dataset(data)  # 60 min of one cell
    sel = select_data(ds, [], recent_min=10.0, holdout_min=3.0, older_share=0.5, block_min=5.0,
                      horizon_s=10.0, seed=0)
    n = len(ds)
    # held out: the last 3 minutes, as recorded
    assert len(sel.holdout) == 1800
    assert np.array_equal(sel.holdout.t_s, ds.t_s[n - 1800:])
    # trained on: the 10 minutes before them (not the horizon just before), and older blocks
    src = sel.lineage["sources"]
    recent, older = src[0], src[1]
    assert recent["role"] == "recent" and recent["samples"] == 6000 and recent["weight"] == 1.0
    assert older["role"] == "older" and 3000 <= older["samples"] < 3000 + 3000
    assert 0 < older["weight"] < 1 and len(sel.train) == recent["samples"] + older["samples"]
    hold_t0 = sel.lineage["holdout"]["ranges"][0][1]
    for r, _, t1 in recent["ranges"] + older["ranges"]:
        if r == sel.lineage["holdout"]["ranges"][0][0]:
            assert t1 + 10.0 <= hold_t0 + 1e-9  # never reaches into the held-out minutes
    # each stretch is its own run in the training set: no learning window bridges two
    assert len(np.unique(sel.train.run)) == len(recent["ranges"]) + len(older["ranges"])
    assert sel.lineage["fingerprint"] == sel.train.fingerprint()
    with pytest.raises(RetrainError, match="needs 59.5 min held out and at least 2 min"):
        select_data(ds, [], recent_min=10.0, holdout_min=59.5, older_share=0.5, block_min=5.0,
                    horizon_s=10.0, seed=0)
    with pytest.raises(RetrainError, match=r"only 1.0 min of recent data \(need 2\)"):
        select_data(ds, [], recent_min=1.0, holdout_min=3.0, older_share=0.5, block_min=5.0,
                    horizon_s=10.0, seed=0)


def test_the_ranking_error_ignores_an_offset_and_a_scale_but_not_a_wrong_order():
    rng = np.random.default_rng(0)
    y = rng.uniform(5.0, 20.0, 400)
    noisy = y + rng.normal(0.0, 1.0, 400)
    assert ranking_mse(noisy, y) == pytest.approx(1.0, rel=0.15)
    # a model that predicts a uniform change wrong (thresholds inflated: every place longer)
    # has a large MSE and the same ranking error: it still picks the same boxes
    shifted = 0.6 * noisy - 2.0
    assert np.mean((shifted - y) ** 2) > 20.0
    assert ranking_mse(shifted, y) == pytest.approx(ranking_mse(noisy, y))
    # one that orders the states the wrong way round explains nothing: var(y)
    assert ranking_mse(-noisy, y) == pytest.approx(np.var(y))
    assert ranking_mse(np.full(400, 9.0), y) == pytest.approx(np.var(y))


def test_an_improvement_counts_by_place_motions_not_by_samples():
    rng = np.random.default_rng(1)
    blocks = np.repeat(np.arange(18), 40)  # 18 place motions of 40 samples each
    per = 30.0 + rng.gamma(1.0, 4.0, 18)
    per[0] = 230.0  # one place the running model got badly wrong
    parent = per[blocks]  # one motion's samples err alike
    # the candidate is better on average but not clearly: it fixes that one place and is a
    # little worse on the 17 others; 720 samples would make it look certain, 18 motions do not
    cand = parent + np.where(np.arange(18) == 0, -200.0, 1.5)[blocks]
    assert np.mean(cand) < 0.9 * np.mean(parent)
    z, k = improvement_z(parent, cand, blocks)
    assert k == 18 and 0.0 < z < 1.0
    z, _ = improvement_z(parent, 0.5 * parent + rng.normal(0, 0.1, parent.shape), blocks)
    assert z > 3.0  # better on every motion
    assert improvement_z(parent[:40], cand[:40], blocks[:40]) == (0.0, 1)


def _staircase_cell(n: int, seed: int, *, inflation: float = 1.0, areas_y: float = 1.0
                    ) -> Dataset:
    """``n`` samples of a cell whose safety slows the robot by the robot-human distance (a
    staircase, its distances x ``inflation``), the operator at two areas (y = +-areas_y)."""
    rng = np.random.default_rng(seed)
    h_op = rng.integers(0, 2, n)
    x_h = np.column_stack([rng.normal(1.2, 0.3, n), np.where(h_op == 0, areas_y, -areas_y)
                           + rng.normal(0.0, 0.2, n), np.full(n, 1.0)])
    x_r = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n),
                           np.full(n, 0.3)])
    d = np.linalg.norm(x_r[:, :2] - x_h[:, :2], axis=1) / inflation
    s = np.select([d < 0.8, d < 1.4], [0.2, 0.6], 1.0)
    meta = {"ops": ["a", "b"], "actions": ["box1"], "dt_s": 0.1}
    return Dataset(Path("cell"), meta, np.zeros(n, dtype=int), 0.1 * np.arange(n), x_r, x_h,
                   np.zeros((n, 3)), h_op, s)


def test_the_same_cell_is_told_by_the_safety_response_and_the_areas():
    older = _staircase_cell(20000, 0)
    parent = GoalTable(("a", "b"), np.array([[1.2, 1.0, 1.0], [1.2, -1.0, 1.0]]),
                       np.full(2, 0.1))

    def check(recent: Dataset) -> dict:
        mu = np.array([recent.x_h[recent.h_op == j].mean(axis=0) for j in (0, 1)])
        goals = GoalTable(("a", "b"), mu, np.full(2, 0.1))
        return same_cell([(older, np.arange(len(older)))], recent, parent, goals, ["a", "b"])

    same = check(_staircase_cell(3000, 1))  # the operator's habits are not in these columns
    assert same["same"] and same["safety_shift"] < 0.02 and same["areas_shift_m"] < 0.05
    assert same["safety_bins"] >= 10
    inflated = check(_staircase_cell(3000, 2, inflation=1.5))
    assert not inflated["same"] and inflated["safety_shift"] > 0.1
    assert inflated["areas_shift_m"] < 0.05  # the areas are where they were
    moved = check(_staircase_cell(3000, 3, areas_y=1.8))
    assert not moved["same"] and moved["areas_shift_m"] == pytest.approx(0.8, abs=0.05)
    moved["older_share"] = 0.0
    assert "areas moved up to 0.8" in describe_same_cell(moved)
    inflated["older_share"] = 0.0
    assert "distance moved" in describe_same_cell(inflated) and "(changed" in \
        describe_same_cell(inflated).split(";")[0]
    # nothing to compare (no human estimate in the recent data): not the same, as far as known
    blind = _staircase_cell(3000, 4)
    blind.x_h[:] = np.nan
    assert same_cell([(older, np.arange(len(older)))], blind, parent, parent, [])["same"] is False


def test_older_blocks_keep_the_goals_of_their_own_time():
    """After the operator's areas moved, an older sample trained with the new goal would say
    the operator walked to where they did not: with own goals each older block takes its
    operations' places of its own time, and the areas no longer decide the same-cell check."""
    from runtime.learning.features import build_features

    before, after = _staircase_cell(12000, 0), _staircase_cell(6000, 5, areas_y=1.8)
    live = Dataset(Path("cell"), before.meta, np.zeros(18000, dtype=int),
                   0.1 * np.arange(18000),
                   *(np.concatenate([getattr(before, k), getattr(after, k)])
                     for k in ("x_r", "x_h", "g_r", "h_op", "s")))
    parent = GoalTable(("a", "b"), np.array([[1.2, 1.0, 1.0], [1.2, -1.0, 1.0]]),
                       np.full(2, 0.1))
    kw = dict(recent_min=5.0, holdout_min=2.0, older_share=1.0, block_min=5.0, horizon_s=1.0,
              seed=0)
    sel = select_data(live, [], own_goals=parent, **kw)
    tr = sel.train
    assert tr.g_h is not None and not np.isnan(tr.g_h).any()
    moved = tr.t_s >= 1200.0 - 1e-9  # the samples recorded after the areas moved
    assert moved.sum() >= 3000 and (~moved).sum() >= 1000  # recent data and older blocks
    assert np.allclose(np.abs(tr.g_h[moved, 1]), 1.8, atol=0.05)
    assert np.allclose(np.abs(tr.g_h[~moved, 1]), 1.0, atol=0.05)
    assert sel.goals is not None and sel.seen == ["a", "b"]
    assert np.allclose(np.abs(sel.goals.mu[:, 1]), 1.8, atol=0.05)  # the model's: the new
    assert sel.lineage["human_goals"] == "older blocks their own"
    w = build_features(tr, sel.goals, 1.0)  # the network's g_h inputs are the samples' own
    assert np.array_equal(w.X[:, 9:12], tr.g_h[w.index].astype(np.float32))
    # the one table for every sample, as before: no per-sample goals
    assert select_data(live, [], **kw).train.g_h is None
    # the check: the safety's response decides; the areas are told
    older = [(before, np.arange(len(before)))]
    check = same_cell(older, after, parent, sel.goals, sel.seen, areas_matter=False)
    assert check["same"] and check["areas_shift_m"] == pytest.approx(0.8, abs=0.05)
    check["older_share"] = 1.0
    assert "older data keep the areas of their time" in describe_same_cell(check)
    assert not same_cell(older, after, parent, sel.goals, sel.seen)["same"]
    inflated = _staircase_cell(3000, 2, inflation=1.5)
    assert not same_cell(older, inflated, parent, parent, ["a", "b"],
                         areas_matter=False)["same"]


def _run_tasks(ctl, n: int) -> None:
    target = ctl.tasks_done + n
    while ctl.tasks_done < target:
        ctl.clock.sleep_until(ctl.now_s + ctl.tick_s)
        ctl.tick()


def _tick_until(ctl, pred, what: str, timeout_s: float = 600.0) -> int:
    """Tick the controller (virtual time) until ``pred()``; the ticks it took."""
    deadline = time.monotonic() + timeout_s
    n = 0
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s:.0f} s")
        ctl.clock.sleep_until(ctl.now_s + ctl.tick_s)
        ctl.tick()
        n += 1
        time.sleep(0.005)
    return n


def test_a_worse_candidate_is_not_swapped_and_is_kept_as_rejected(registry, learning_session,
                                                                  lh, cell_model):
    from runtime.experiments.adaptation import apply_change, changed_config

    _, _, cfg = cell_model
    # the trained candidate only: the running network with the goal table of these few
    # minutes (this session's operator) can validate better here, and is tested on its own
    s = learning_session(registry, station=lh.learning_station(registry, recent_min=6.0,
                                                               parent_network=False))
    ctl, ln = s.controller, s.learner
    # a passing disturbance: the safety distances inflated for 20 tasks, then as before; the
    # operator asks for a retraining once the cell is back to normal for a few minutes
    apply_change(s, changed_config(cfg, "thresholds"))
    _run_tasks(ctl, 20)
    apply_change(s, cfg)
    _run_tasks(ctl, 10)
    assert ln.request("test") == "retraining requested"  # the HMI's button
    lh.wait_learner(ln)
    st = ln.status()
    assert st["last"]["model"] == "m0002" and st["last"]["verdict"] == "rejected"
    assert "held-out MSE" in st["last"]["why"] and st["rejected"] == 1
    (e,) = [x for x in registry.entries() if x.id == "m0002"]
    assert e.status == "rejected" and e.parent == "m0001" and e.reason == "operator"
    assert e.validation["candidate_mse"] > 0.9 * e.validation["parent_mse"]
    assert e.validation["verdict"] == "worse"
    rej = [x for x in registry.log() if x["event"] == "rejected"]
    assert rej and "held-out MSE" in rej[0]["why"]
    from runtime.learning.model import SlowdownModel

    SlowdownModel.load(registry.model_dir("m0002"), cfg)  # kept whole, with its figures
    _run_tasks(ctl, 3)
    assert registry.current() == "m0001" and ln.running_id == "m0001"
    assert str(ctl.model.path) == str(registry.model_dir("m0001"))
    assert ctl.snapshot(history=False)["staged_policy"] is None


def test_the_running_network_with_the_areas_where_they_are_can_be_the_candidate(
        tmp_path, learning_session, lh, cell_model):
    """The areas moved in miniature: the running model's goal table has every operation where
    another one is (mirrored). The candidate of a short window is then the running network
    with the recent goals (no training; its weights byte for byte), validated as any other,
    and the trained one's figures are kept beside it."""
    import shutil

    from runtime.learning.model import WEIGHTS, SlowdownModel

    model, _, cfg = cell_model
    moved = tmp_path / "moved-model"
    shutil.copytree(model, moved)
    meta = json.loads((moved / "model.json").read_text())
    true_mu = np.array(meta["goal_table"]["mu_m"], dtype=float)
    meta["goal_table"]["mu_m"] = (true_mu * [1.0, -1.0, 1.0]).tolist()
    (moved / "model.json").write_text(json.dumps(meta))
    reg = Registry.create(tmp_path / "registry", cfg)
    reg.promote(reg.add(moved, cfg=cfg), by="test")
    s = learning_session(reg, station=lh.learning_station(
        reg, recent_min=4.0, retrain_on_drift=False, parent_network=True))
    ctl, ln = s.controller, s.learner
    _run_tasks(ctl, 20)
    ln.request("test")
    lh.wait_learner(ln)
    (e,) = [x for x in reg.entries() if x.id == "m0002"]
    lin = json.loads((reg.model_dir("m0002") / "model.json").read_text())["lineage"]
    v = lin["validation"]
    assert lin["network"] == "the running model's, with the recent goal table", v
    assert v["verdict"] == "better" and v["ratio"] < 0.5  # the goals were the error
    assert v["trained_network"]["candidate_ranking_mse"] >= v["candidate_ranking_mse"]
    assert reg.current() == "m0002" and ln.status()["last"]["verdict"] == "promoted"
    assert "network: the running model's, with the recent goal table (the trained one: " \
        in ln.status()["last"]["why"]
    assert (reg.model_dir("m0002") / WEIGHTS).read_bytes() == (moved / WEIGHTS).read_bytes()
    cand = SlowdownModel.load(reg.model_dir("m0002"), cfg)
    seen = [cand.goal_table.names.index(o) for o in lin["goal_table"]["ops_seen"]]
    assert seen and np.allclose(cand.goal_table.mu[seen], true_mu[seen], atol=0.3)
    _run_tasks(ctl, 2)  # swapped in at a task boundary
    assert str(ctl.model.path) == str(reg.model_dir("m0002"))
    lh.wait_for(lambda: ln.running_id == "m0002", "the learner saw the swap")


def _state(reg: Registry, live, lh) -> tuple:
    return (reg.ids(), reg.current(), lh.tree_digest(reg.root / "models"))


def test_a_killed_retraining_changes_nothing_and_is_reported(registry, learning_session, lh):
    s = learning_session(registry, station=lh.learning_station(registry, recent_min=5.0))
    ctl, ln = s.controller, s.learner
    _run_tasks(ctl, 18)
    before = _state(registry, s.out, lh)
    data_before = (s.out / "samples.csv").read_bytes()
    ln.request("test")
    _tick_until(ctl, lambda: ln.job is not None, "the job started")
    job = ln.job
    ticks = _tick_until(ctl, lambda: job.progress().get("stage") == "training",
                        "the job training")
    assert ticks > 0  # the cell went on while the process worked
    os.kill(job.pid, signal.SIGKILL)
    _tick_until(ctl, lambda: not ln.busy, "the learner settled")
    st = ln.status()
    assert st["last"]["verdict"] == "failed" and "killed by SIGKILL" in st["last"]["why"]
    assert st["failed"] == 1 and st["running"] == "m0001"
    assert _state(registry, s.out, lh) == before  # no model, the same current one, bytes
    assert not registry.incoming_dir("m0002").exists()
    failed = [e for e in registry.log() if e["event"] == "retrain_failed"]
    assert failed and failed[0]["job"] == "m0002" and failed[0]["exit"] == -signal.SIGKILL
    # the recorded data: as they were, and still being recorded
    n = len(data_before)
    _run_tasks(ctl, 1)
    assert (s.out / "samples.csv").read_bytes()[:n] == data_before
    assert str(ctl.model.path) == str(registry.model_dir("m0001"))


def test_a_crashed_retraining_changes_nothing_and_is_reported(registry, learning_session, lh,
                                                              tmp_path, monkeypatch):
    # the process crashes while writing the candidate (an exception it does not handle)
    fake = tmp_path / "inject"
    fake.mkdir()
    (fake / "sitecustomize.py").write_text(
        "import safetensors.torch as _st\n"
        "def _boom(*a, **k):\n"
        "    raise RuntimeError('injected crash while writing the candidate')\n"
        "_st.save_file = _boom\n")
    s = learning_session(registry, station=lh.learning_station(registry, recent_min=5.0))
    ctl, ln = s.controller, s.learner
    _run_tasks(ctl, 18)
    before = _state(registry, s.out, lh)
    monkeypatch.setenv("PYTHONPATH", str(fake))
    ln.request("test")
    _tick_until(ctl, lambda: ln.job is not None, "the job started")
    monkeypatch.delenv("PYTHONPATH")
    _tick_until(ctl, lambda: not ln.busy, "the learner settled")
    st = ln.status()
    assert st["last"]["verdict"] == "failed" and st["last"]["why"].startswith("crashed")
    assert "injected crash" in st["last"]["why"]
    assert _state(registry, s.out, lh) == before
    assert not registry.incoming_dir("m0002").exists()


def test_a_candidate_on_another_cells_data_is_refused(registry, tmp_path, cell_model, lh):
    from runtime.collect import collect
    from runtime.config import load_scenario

    model, _, cfg = cell_model
    other = load_scenario("paper-sim")
    collect(other, 8.0, tmp_path / "sim-data", seed=1, progress=False)
    before = _state(registry, None, lh)
    job, spec = start_job(registry, scenario="paper-real", parent="m0001", reason="operator",
                          live=tmp_path / "sim-data", older=[], seed=0, t_s=None, by="test",
                          holdout_min=2.0)
    job.wait(600)
    out = settle_job(registry, job, {"id": spec.id, "parent": "m0001", "reason": "operator"})
    assert out["verdict"] == "failed" and out["why"].startswith("refused")
    assert "scenario: for cell 'paper-sim'" in out["why"] and "paper-real" in out["why"]
    assert _state(registry, None, lh) == before
    # a model of another cell cannot be added or promoted either
    foreign = tmp_path / "foreign"
    import shutil

    shutil.copytree(model, foreign)
    meta = json.loads((foreign / "model.json").read_text())
    (foreign / "model.json").write_text(json.dumps({**meta, "scenario": "paper-sim"}))
    with pytest.raises(RegistryError, match=r"foreign/model.json: scenario: for cell "
                                            r"'paper-sim'; the registry .* is for cell"):
        registry.add(foreign)
    (foreign / "model.json").write_text(json.dumps({**meta, "actions": ["a", "b"]}))
    with pytest.raises(RegistryError, match=r"model.json: actions: \['a', 'b'\] differ"):
        registry.add(foreign)
    assert _state(registry, None, lh) == before


def test_fine_tuning_starts_from_the_running_network(cell_model):
    """train_init "parent": the candidate is the running network trained further, with its K,
    layers and input normalization; the network it starts from is the early stopping's first
    candidate, so with nothing learnt (learning rate 0) it is returned as it was."""
    from runtime.learning.model import SlowdownModel
    from runtime.learning.train import train_model
    from runtime.learning.validation import holdout_predictions

    model, data, cfg = cell_model
    parent = SlowdownModel.load(model, cfg)
    ds = load_dataset(data)
    part = select_data(ds, [], recent_min=8.0, holdout_min=2.0, older_share=0.0,
                       block_min=5.0, horizon_s=parent.horizon_s, seed=0)
    kw = dict(horizon_s=parent.horizon_s, seed=1, feature_set=parent.feature_set,
              target=parent.target, pick_m=cfg.robot.pick_position_m,
              goal_table=parent.goal_table, max_epochs=3, hidden_layers=2, k=3)
    still = train_model(part.train, init_from=parent, lr=0.0, **kw).model
    assert still.meta["k"] == parent.k and still.meta["hidden_layers"] == \
        parent.meta["hidden_layers"]  # the parent's, not the k=3, 2 layers asked for
    assert still.meta["x_mean"] == parent.meta["x_mean"]
    p0, y, _ = holdout_predictions(parent, part.holdout, cfg.robot.pick_position_m)
    p1, _, _ = holdout_predictions(still, part.holdout, cfg.robot.pick_position_m)
    assert np.allclose(p0, p1, atol=1e-5)
    # where the running network is wrong (here: given each operation's goal at another's
    # place), it learns; and it is never worse than where it started on its validation split
    mirrored = GoalTable(parent.goal_table.names, parent.goal_table.mu * [1.0, -1.0, 1.0],
                         parent.goal_table.sigma)
    kw["goal_table"] = mirrored
    start = train_model(part.train, init_from=parent, lr=0.0, **kw).model
    tuned = train_model(part.train, init_from=parent, **kw).model
    assert tuned.meta["val_mse"] < 0.9 * start.meta["val_mse"]
    p2, _, _ = holdout_predictions(tuned, part.holdout, cfg.robot.pick_position_m)
    p3, _, _ = holdout_predictions(start, part.holdout, cfg.robot.pick_position_m)
    assert np.mean((p2 - y) ** 2) < np.mean((p3 - y) ** 2)
