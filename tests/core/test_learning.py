"""Targets, K estimation, the network's shape, the numpy inference path, model files."""

import json

import numpy as np
import pytest
import torch

from runtime.learning.clusters import estimate_k
from runtime.learning.features import FEATURE_SETS, window_mean
from runtime.learning.model import ModelError, SlowdownModel
from runtime.learning.network import FoldedNet, SlowdownNet


def test_window_mean_is_the_mean_of_the_next_n_plus_1_samples():
    s = np.arange(10, dtype=float)
    y = window_mean(s, 3)
    assert y[0] == pytest.approx(np.mean([0, 1, 2, 3]))
    assert y[6] == pytest.approx(np.mean([6, 7, 8, 9]))
    assert np.isnan(y[7:]).all()


@pytest.mark.parametrize("k", [3, 5, 10])
def test_k_from_a_staircase(k):
    rng = np.random.default_rng(0)
    s = rng.choice(np.linspace(0, 1, k), 5000)
    assert estimate_k(s) == k


def test_k_from_continuous_values_is_small():
    rng = np.random.default_rng(1)
    s = np.clip(np.concatenate([rng.normal(0.2, 0.03, 2000), rng.normal(0.8, 0.03, 2000)]), 0, 1)
    assert estimate_k(s) == 2


def test_network_shape_follows_the_paper():
    net = SlowdownNet(12, 5, hidden_layers=5, width=64)
    lin = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in lin] == [64, 64, 64, 64, 5, 1]
    assert sum(isinstance(m, torch.nn.BatchNorm1d) for m in net.modules()) == 4
    net.eval()
    x = torch.randn(7, 12)
    # the softmax layer output sums to one
    h = torch.softmax(net.head(net.body(x)), -1)
    assert torch.allclose(h.sum(-1), torch.ones(7))
    assert net(x).shape == (7,)


def test_folded_numpy_path_equals_torch():
    torch.manual_seed(0)
    net = SlowdownNet(12, 4, hidden_layers=3)
    net.train()
    for _ in range(3):  # give BatchNorm non-trivial running statistics
        net(torch.randn(64, 12) * 2 + 1)
    net.eval()
    mean, std = np.full(12, 0.5), np.full(12, 2.0)
    f = FoldedNet(net, mean, std)
    x = np.random.default_rng(0).normal(size=(20, 12)).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.from_numpy((x - mean.astype(np.float32)) / std.astype(np.float32)))
    np.testing.assert_allclose(f(x), ref.numpy(), atol=1e-5)


def test_model_load_errors(trained_model, tmp_path):
    from runtime.config import load_scenario

    model_dir, cfg = trained_model
    m = SlowdownModel.load(model_dir, cfg)
    assert tuple(m.meta["features"]) == FEATURE_SETS[cfg.learning.features]
    # a model for other features
    meta = json.loads((model_dir / "model.json").read_text())
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.safetensors").write_bytes((model_dir / "model.safetensors").read_bytes())
    feats = list(meta["features"])
    meta2 = dict(meta, features=feats[:-3] + ["v_h_z", "a_h_x", "a_h_y"])
    (bad / "model.json").write_text(json.dumps(meta2))
    with pytest.raises(ModelError, match="features: model was trained on"):
        SlowdownModel.load(bad, cfg)
    # metadata that does not match the weights
    (bad / "model.json").write_text(json.dumps(dict(meta, k=meta["k"] + 2)))
    with pytest.raises(ModelError, match=r"model\.safetensors: head\.weight: shape"):
        SlowdownModel.load(bad, cfg)
    # a model for another scenario
    with pytest.raises(ModelError, match="ops: model knows operations"):
        SlowdownModel.load(model_dir, load_scenario("paper-sim"))
    # corrupt weights
    (bad / "model.json").write_text(json.dumps(meta))
    (bad / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(ModelError, match="unreadable safetensors"):
        SlowdownModel.load(bad, cfg)


def test_an_ensemble_predicts_the_mean_of_its_members_and_round_trips(trained_model, tmp_path):
    from runtime.dataset import load_dataset
    from runtime.learning.train import train_model

    model_dir, cfg = trained_model
    ds = load_dataset(SlowdownModel.load(model_dir).meta["data"]["path"])
    res = train_model(ds, horizon_s=14.0, max_epochs=3, ensemble=2)
    m = res.model
    assert m.meta["ensemble"] == 2 and len(m.meta["member_val_mse"]) == 2
    X = np.random.default_rng(0).normal(size=(50, 12)).astype(np.float32) + m.meta["x_mean"]
    members = [FoldedNet(n, np.asarray(m.meta["x_mean"]), np.asarray(m.meta["x_std"]))(X)
               for n in m.net.members]
    assert not np.allclose(members[0], members[1])  # different seeds, different networks
    assert np.allclose(m.predict(X), (members[0] + members[1]) / 2, atol=1e-5)
    assert np.allclose(m.predict(X), m.predict_torch(X), atol=1e-4)
    back = SlowdownModel.load(m.save(tmp_path / "ens"), cfg)
    assert np.allclose(back.predict(X), m.predict(X), atol=1e-6)
    # metadata that says one network for two networks' weights
    meta = json.loads((tmp_path / "ens" / "model.json").read_text())
    (tmp_path / "ens" / "model.json").write_text(json.dumps(dict(meta, ensemble=1)))
    with pytest.raises(ModelError, match="model.safetensors"):
        SlowdownModel.load(tmp_path / "ens", cfg)
    (tmp_path / "ens" / "model.json").write_text(json.dumps(dict(meta, ensemble=0)))
    with pytest.raises(ModelError, match="ensemble: must be a positive integer"):
        SlowdownModel.load(tmp_path / "ens", cfg)


def test_the_blocked_split_keeps_each_minute_of_a_recording_in_one_set(trained_model):
    from runtime.dataset import load_dataset
    from runtime.learning.features import build_features, goal_table_from_dataset
    from runtime.learning.train import BLOCK_S, split_order

    model_dir, _ = trained_model
    ds = load_dataset(SlowdownModel.load(model_dir).meta["data"]["path"])
    rows = build_features(ds, goal_table_from_dataset(ds), 14.0).index
    n, n_test = len(rows), int(round(0.2 * len(rows)))
    order = split_order(ds, rows, "blocked", 0)
    assert sorted(order.tolist()) == list(range(n))  # a permutation of all usable samples
    block = ds.run[rows] * 1_000_000 + np.floor(ds.t_s[rows] / BLOCK_S).astype(np.int64)
    test_blocks = set(block[order[:n_test]].tolist())
    train_blocks = set(block[order[n_test:]].tolist())
    assert len(test_blocks & train_blocks) <= 1  # only the block cut at the 20% mark is shared
    # by sample instead, nearly every minute has samples on both sides
    rnd = split_order(ds, rows, "random", 0)
    shared = set(block[rnd[:n_test]].tolist()) & set(block[rnd[n_test:]].tolist())
    assert len(shared) > 0.9 * len(set(block.tolist()))
    assert np.array_equal(rnd, np.random.default_rng(0).permutation(n))  # the paper's, as before
    with pytest.raises(ValueError, match="split must be one of random, blocked"):
        split_order(ds, rows, "by-day", 0)


def test_a_blocked_model_says_so_in_its_metadata(trained_model):
    from runtime.dataset import load_dataset
    from runtime.learning.train import train_model

    model_dir, _ = trained_model
    ds = load_dataset(SlowdownModel.load(model_dir).meta["data"]["path"])
    m = train_model(ds, horizon_s=14.0, max_epochs=2, split="blocked").model
    assert m.meta["split"]["kind"] == "random by 60 s block of each recording"
    assert SlowdownModel.load(model_dir).meta["split"]["kind"] == "random by sample"


def test_a_layer_grid_keeps_the_count_with_the_lowest_validation_mse(trained_model, tmp_path):
    from runtime.dataset import load_dataset
    from runtime.learning.train import train_from_dataset, train_model

    model_dir, cfg = trained_model
    data = SlowdownModel.load(model_dir).meta["data"]["path"]
    ds = load_dataset(data)
    res = train_model(ds, horizon_s=14.0, max_epochs=4, layer_grid=(1, 3))
    m = res.model
    search = m.meta["layer_search"]
    assert [e["hidden_layers"] for e in search] == [1, 3]
    assert all(e["val_mse"] > 0 and 1 <= e["epochs"] <= 4 for e in search)
    best = min(search, key=lambda e: e["val_mse"])
    assert m.meta["hidden_layers"] == best["hidden_layers"]
    assert m.meta["val_mse"] == pytest.approx(best["val_mse"], rel=1e-5)
    # the kept network is the one of that depth, and each candidate is the one trained alone
    alone = {L: train_model(ds, horizon_s=14.0, max_epochs=4, hidden_layers=L)
             for L in (1, 3)}
    for e in search:
        assert alone[e["hidden_layers"]].model.meta["val_mse"] == pytest.approx(e["val_mse"],
                                                                              rel=1e-5)
    assert res.test_mse == pytest.approx(alone[best["hidden_layers"]].test_mse, rel=1e-5)
    X = np.random.default_rng(1).normal(size=(20, 12)).astype(np.float32) + m.meta["x_mean"]
    back = SlowdownModel.load(m.save(tmp_path / "grid"), cfg)
    assert back.meta["layer_search"] == search
    assert np.allclose(back.predict(X), m.predict(X), atol=1e-6)
    # the scenario's learning.layer_grid applies unless a layer count is given
    from dataclasses import replace

    gcfg = replace(cfg, learning=replace(cfg.learning, layer_grid=(2, 1), max_epochs=2))
    assert [e["hidden_layers"] for e in train_from_dataset(
        data, gcfg, tmp_path / "g2", horizon_s=14.0).model.meta["layer_search"]] == [2, 1]
    assert "layer_search" not in train_from_dataset(
        data, gcfg, tmp_path / "g3", horizon_s=14.0, hidden_layers=2).model.meta
    with pytest.raises(ValueError, match="layer_grid must be distinct layer counts >= 1"):
        train_model(ds, horizon_s=14.0, max_epochs=1, layer_grid=(2, 2))


def test_the_kept_network_is_the_moving_average_of_the_weights(trained_model):
    from runtime.dataset import load_dataset
    from runtime.learning.features import build_features, goal_table_from_dataset
    from runtime.learning.train import split_order, train_model

    model_dir, _ = trained_model
    ds = load_dataset(SlowdownModel.load(model_dir).meta["data"]["path"])
    raw = train_model(ds, horizon_s=14.0, max_epochs=6, ema_decay=0.0).model
    avg = train_model(ds, horizon_s=14.0, max_epochs=6, ema_decay=0.9).model
    assert (raw.meta["ema_decay"], avg.meta["ema_decay"]) == (0.0, 0.9)
    assert avg.meta["batch_size"] == 2048
    # the same split and initialisation: the average is another network ...
    assert raw.meta["split"] == avg.meta["split"]
    w = build_features(ds, goal_table_from_dataset(ds, 0.1), 14.0)
    assert np.abs(avg.predict(w.X) - raw.predict(w.X)).max() > 1e-3
    # ... and the one early stopping scored: its MSE on the validation rows is the recorded one
    perm = split_order(ds, w.index, "random", 0)
    n_test = int(round(0.2 * len(w.y)))
    val = perm[n_test:][:int(round(0.1 * (len(w.y) - n_test)))]
    for m in (raw, avg):
        mse = float(np.mean((m.predict(w.X[val]) - w.y[val]) ** 2))
        assert mse == pytest.approx(m.meta["val_mse"], rel=1e-3)
    with pytest.raises(ValueError, match=r"ema_decay must be in \[0, 1\), not 1.0"):
        train_model(ds, horizon_s=14.0, max_epochs=1, ema_decay=1.0)
