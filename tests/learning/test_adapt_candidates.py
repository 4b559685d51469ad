"""The adapting cell's candidates (issue 31): a fine-tuned candidate starts from its parent's
weights and its lineage says so; the swap rule on made-up equal, worse and better candidates;
an ops-input model's candidates each forecast with the operations model they run with."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from runtime.dataset import DatasetWriter, load_dataset
from runtime.learning.jobspec import JobSpec
from runtime.learning.retrain import run_job
from runtime.learning.selection import select_data
from runtime.learning.validation import validate
from runtime.scheduling.base import GoalTable

pytestmark = pytest.mark.timeout(2400)  # a bound on hanging (trainings), not a speed check


@pytest.fixture(scope="module")
def small_cell(tmp_path_factory):
    """(scenario file, data, cfg, model dir): paper-real trained for 3 epochs (so that the
    retraining jobs here are short), 20 min of its random-policy data, a motion model of them
    registered as m0001."""
    from runtime.config import load_scenario
    from runtime.episode import EpisodeRunner
    from runtime.learning.train import train_from_dataset
    from runtime.scheduling import make_policy

    d = tmp_path_factory.mktemp("small-cell")
    cfg = load_scenario("paper-real")
    toml = d / "paper-real.toml"
    toml.write_text(Path(cfg.source).read_text().replace("max_epochs = 400", "max_epochs = 3"))
    cfg = load_scenario(str(toml))
    assert cfg.learning.max_epochs == 3
    w = DatasetWriter(d / "data", cfg.name, cfg.dt_s, [a.button for a in cfg.human.areas],
                      [b.name for b in cfg.robot.boxes])
    for run in range(2):
        w.new_run()
        EpisodeRunner(cfg, seed=300 + run, sink=w.sample,
                      policy_factory=lambda e, s=run: make_policy("random", cfg, seed=s)
                      ).run(cfg.tasks_per_run)
    w.close()
    train_from_dataset(d / "data", cfg, d / "model", hidden_layers=2)
    return toml, d / "data", cfg, d / "model"


def _registry(root: Path, cfg, model: Path):
    from runtime.learning.registry import Registry

    reg = Registry.create(root, cfg)
    reg.promote(reg.add(model, cfg=cfg), by="test")
    return reg


def _job(registry, toml, data, **fields) -> dict:
    mid = registry.allocate_id()
    spec = JobSpec(id=mid, registry=str(registry.root), scenario=str(toml), parent="m0001",
                   reason="operator", live=str(data), recent_min=8.0, holdout_min=2.0,
                   older_share=0.0, seed=0, **fields)
    spec.write(registry.job_dir(mid))
    run_job(registry.job_dir(mid))
    # the process's candidate, whole, before the cell's learner enters it in the log
    return json.loads((_dir(registry, mid) / "model.json").read_text())


def _dir(registry, mid: str) -> Path:
    return registry.root / "models" / mid


def test_a_fine_tuned_candidate_starts_from_its_parents_weights_and_says_so(tmp_path,
                                                                           small_cell):
    from runtime.learning.model import WEIGHTS

    toml, data, cfg, model = small_cell
    registry = _registry(tmp_path / "registry", cfg, model)
    parent = json.loads((model / "model.json").read_text())
    digest = hashlib.sha256((model / WEIGHTS).read_bytes()).hexdigest()
    tuned = _job(registry, toml, data, train_init="parent", parent_network=False)
    lin = tuned["lineage"]
    assert lin["trained_from"] == "parent" and lin["network"] == "trained"
    assert lin["init_weights_sha256"] == digest  # the parent's weights file, as registered
    assert lin["parent"] == "m0001"
    # the parent's network shape and input normalization, not the scenario's 5 layers
    for k in ("k", "hidden_layers", "hidden_width", "x_mean", "x_std"):
        assert tuned[k] == parent[k], k
    assert tuned["hidden_layers"] == 2
    scratch = _job(registry, toml, data, train_init="scratch", parent_network=False)
    assert scratch["lineage"]["trained_from"] == "scratch"
    assert scratch["lineage"]["init_weights_sha256"] is None
    assert scratch["hidden_layers"] == cfg.learning.hidden_layers
    assert scratch["x_mean"] != parent["x_mean"]  # normalized on its own data


# --------------------------------------------------------------------------- the swap rule

PICK = np.array([0.45, 0.0, 0.05])
ABOVE = np.array([0.45, 0.0, 0.2])
BOX = np.array([0.0, 0.6, 0.05])


def _places(tmp_path: Path, n: int, seed: int):
    """``n`` place motions of random length (the operator somewhere else each time), each
    out to the box and back above the pick point, as a recording."""
    rng = np.random.default_rng(seed)
    w = DatasetWriter(tmp_path / "held", "unit", 0.1, ["a"], ["B0"])
    w.new_run()
    t = 0.0

    def row(x, g, xh):
        nonlocal t
        w.sample(t, x, xh, g, 0, 0.5)
        t = round(t + 0.1, 3)

    far = np.array([0.0, 0.6, 0.2])
    for _ in range(n):
        xh = np.array([rng.uniform(0.5, 2.0), rng.uniform(-1.0, 1.0), 1.0])
        out = int(rng.integers(10, 40))
        for _ in range(3):
            row(ABOVE, PICK, xh)
        for k in range(out):
            row(ABOVE + (k / (out - 1)) * (far - ABOVE), BOX, xh)
        for k in range(1, 11):
            row(far + (k / 10) * (ABOVE - far), PICK, xh)
    for _ in range(3):
        row(ABOVE, PICK, xh)
    w.close()
    return load_dataset(tmp_path / "held")


class _Model:
    """A made-up candidate of the place_s target: ``pred`` are its predictions on the held-out
    samples, in their order."""

    feature_set, target, horizon_s = "paper", "place_s", 1.0

    def __init__(self, pred) -> None:
        self.pred = np.asarray(pred, dtype=float)
        self.goal_table = GoalTable(("a",), np.array([[1.0, 0.0, 1.0]]), np.array([0.1]))

    def predict(self, X):
        assert len(X) == len(self.pred)
        return self.pred


def test_the_swap_rule_on_made_up_equal_worse_and_better_candidates(tmp_path):
    """margin 0.1 and min_z 1.0 (the defaults): an equal candidate is no swap, nor a worse one,
    nor one whose error is an offset (the same ranking), nor one better on one place only; one
    better on every place is."""
    from runtime.learning.validation import holdout_predictions

    ds = _places(tmp_path, 24, seed=3)
    _, y, blocks = holdout_predictions(_Zero(), ds, PICK)
    assert blocks.max() == 24
    rng = np.random.default_rng(0)
    err = rng.normal(0.0, 2.0, 25)[blocks]  # one error per place motion
    parent = _Model(y + err)
    pp, _, _ = holdout_predictions(parent, ds, PICK)
    sel = type("Sel", (), {"holdout": ds, "lineage": {"holdout": {"minutes": 4.0}}})()
    spec = JobSpec(id="m0002", registry="r", scenario="s", parent="m0001", reason="drift",
                   live="l")
    assert spec.margin == 0.1 and spec.min_z == 1.0

    def check(pred):
        return validate(_Model(pred), pp, y, blocks, sel, spec, PICK)

    same = check(y + err)
    assert same["verdict"] == "worse" and same["ratio"] == pytest.approx(1.0)
    assert same["improvement_z"] == 0.0
    worse = check(y + 1.5 * err)
    assert worse["verdict"] == "worse" and worse["ratio"] > 2.0
    shifted = check(y + err + 3.0)  # an overall offset: a worse MSE, the same ranking
    assert shifted["verdict"] == "worse"
    assert shifted["ranking_ratio"] == pytest.approx(1.0, abs=1e-3)
    better = check(y + 0.5 * err)
    assert better["verdict"] == "better" and better["ratio"] == pytest.approx(0.25, abs=1e-3)
    assert better["places"] == 24 and better["improvement_z"] > 1.0
    # right on the place the parent got most wrong, a little worse elsewhere: better on
    # average, not clearly (the improvement is one place's)
    worst = blocks[int(np.argmax(np.abs(err)))]
    one = check(np.where(blocks == worst, y, y + 1.05 * err))
    assert one["ratio"] < 0.9 and one["verdict"] == "worse" and 0 < one["improvement_z"] < 1.0


class _Zero:
    feature_set, target, horizon_s = "paper", "place_s", 1.0
    goal_table = GoalTable(("a",), np.array([[1.0, 0.0, 1.0]]), np.array([0.1]))

    def predict(self, X):
        return np.zeros(len(X))


def test_an_ops_parents_candidates_forecast_with_their_own_operations(tmp_path, small_cell):
    """An ops-input running model retrained: the trained candidate's inputs are forecast by
    the operations model of its training data, the untrained one (the running network with the
    recent goal table) keeps the running model's: a new operations model under the old weights
    fitted the changed habits 4x worse (bench/ops_habits.py), and both are validated with the
    operations model they would run with."""
    from runtime.learning.model import WEIGHTS, SlowdownModel
    from runtime.learning.opmodel import OperationModel
    from runtime.learning.train import train_from_dataset

    toml, data, cfg, _ = small_cell
    train_from_dataset(data, cfg, tmp_path / "ops-model", hidden_layers=2, feature_set="ops")
    meta = json.loads((tmp_path / "ops-model" / "model.json").read_text())
    running = meta["operations"]
    recent = select_data(load_dataset(data), [], recent_min=8.0, holdout_min=2.0,
                         older_share=0.0, block_min=5.0, horizon_s=meta["horizon_s"],
                         seed=0).train
    want = OperationModel.from_dataset(recent).to_json()
    assert want != running  # 6 of the 20 minutes
    for parent_network in (False, True):
        reg = _registry(tmp_path / f"registry-{parent_network}", cfg, tmp_path / "ops-model")
        got = _job(reg, toml, data, train_init="parent", parent_network=parent_network)
        lin = got["lineage"]
        m = SlowdownModel.load(_dir(reg, lin["id"]), cfg)
        assert m.feature_set == "ops"
        if lin["network"] == "trained":
            assert got["operations"] == want
        else:
            assert got["operations"] == running
            assert (_dir(reg, lin["id"]) / WEIGHTS).read_bytes() == (
                tmp_path / "ops-model" / WEIGHTS).read_bytes()
        if parent_network:  # both scored, the other's figures kept beside
            v = lin["validation"]
            assert ("parent_network" in v) != ("trained_network" in v)
