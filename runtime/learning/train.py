"""Training the slowdown predictor: `hrc-cell train`.

Dataset -> goal table (mean human position per operation) -> windowed targets -> K from
clustering s -> SlowdownNet -> 80/20 train/test split (seeded, by sample), Adam on MSE with
early stopping on a validation part of the training set (optionally keeping the exponential
moving average of the weights) -> test MSE, a heatmap, and the model directory (see
:mod:`runtime.learning.model`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.config import AUTO, TRAIN_SPLITS
from runtime.dataset import Dataset, load_dataset
from runtime.learning.clusters import estimate_k
from runtime.learning.features import FEATURE_SETS, build_features, goal_table_from_dataset
from runtime.learning.model import FORMAT, VERSION, SlowdownModel
from runtime.learning.opmodel import OperationModel
from runtime.scheduling.base import GoalTable


@dataclass
class TrainResult:
    model: SlowdownModel
    test_mse: float
    train_s: float
    epochs: int
    n_train: int
    n_test: int
    k: int
    test_actual: np.ndarray
    test_pred: np.ndarray


def train_model(ds: Dataset, *, horizon_s: float, hidden_layers: int = 5, width: int = 64,
                k: int | None = None, max_epochs: int = 200, batch_size: int = 2048,
                lr: float = 3e-3, patience: int = 15, seed: int = 0, goal_sigma_m: float = 0.1,
                progress: bool = False, max_train_s: float | None = None,
                ensemble: int = 1, split: str = "random",
                layer_grid: Sequence[int] = (), ema_decay: float = 0.0,
                feature_set: str = "paper", target: str = "mean_s",
                pick_m=None, goal_table: GoalTable | None = None,
                init_from=None) -> TrainResult:
    """Train the slowdown predictor on ``ds``. With a ``layer_grid`` (the paper's suggestion
    for its one hyper-parameter, the number of hidden layers: a grid search), a network is
    trained for every layer count on the same split and the one with the lowest validation MSE
    is kept; the test set is scored only for that one. ``hidden_layers`` is then unused.
    ``ema_decay`` > 0: the network scored and kept is the exponential moving average of the
    weights (and BatchNorm statistics) over the optimizer's steps, not the last step's.
    ``feature_set``: the network's inputs (:data:`runtime.learning.features.FEATURE_SETS`);
    ``target``: what it predicts (:data:`runtime.learning.features.TARGETS`; ``place_s``
    needs ``pick_m``, the cell's pick point). A time target is learned divided by
    ``Y_SCALE[target]`` (so that one learning rate fits both); the model predicts seconds and
    its test MSE is in s^2. ``goal_table``: the human goals to use instead of learning them
    from ``ds`` (a retraining on recent and older data takes them from the recent data:
    runtime/learning/retrain.py). ``init_from`` (a SlowdownModel of one network): fine-tune it
    instead of starting from random weights: its K, layers, width and input normalization
    are kept (``k``, ``hidden_layers``, ``layer_grid`` and ``ensemble`` are then unused), and
    the network it starts from is itself the first candidate of the early stopping."""
    import torch

    from runtime.learning.network import fold

    t_start = time.perf_counter()
    torch.set_num_threads(1)  # a small MLP: one thread is fastest and never oversubscribes
    goals = goal_table if goal_table is not None else goal_table_from_dataset(ds, goal_sigma_m)
    # the ops inputs are forecast with it as stored in model.json (rounded), as live
    ops = OperationModel.from_json(OperationModel.from_dataset(ds).to_json())
    w = build_features(ds, goals, horizon_s, feature_set, target, pick_m, ops)
    y_scale = Y_SCALE[target]
    if init_from is not None:
        if int(init_from.meta.get("ensemble", 1)) != 1:
            raise ValueError("fine-tuning needs a model of one network, not an ensemble")
        k, hidden_layers, width = (int(init_from.meta[f]) for f in
                                   ("k", "hidden_layers", "hidden_width"))
        layer_grid, ensemble = (), 1
    if k is None:
        k = estimate_k(ds.s, seed=seed)
    n = len(w.y)
    if n < 50:
        raise ValueError(f"{ds.path}: only {n} usable samples; collect more data")
    perm = split_order(ds, w.index, split, seed)
    n_test = max(1, int(round(0.2 * n)))
    test_idx, train_all = perm[:n_test], perm[n_test:]
    n_val = max(1, int(round(0.1 * len(train_all))))
    val_idx, train_idx = train_all[:n_val], train_all[n_val:]

    if init_from is not None:  # the network's inputs as it learned them
        x_mean = np.asarray(init_from.meta["x_mean"], dtype=np.float64)
        x_std = np.asarray(init_from.meta["x_std"], dtype=np.float64)
    else:
        x_mean = w.X[train_all].mean(axis=0)
        x_std = w.X[train_all].std(axis=0)
        x_std[x_std < 1e-6] = 1.0  # constant features (e.g. fixed heights) pass through
    Xn = ((w.X - x_mean) / x_std).astype(np.float32)
    Xt = torch.from_numpy(Xn)
    yt = torch.from_numpy((w.y / y_scale).astype(np.float32))

    if ensemble < 1:
        raise ValueError("ensemble must be >= 1")
    if not 0.0 <= ema_decay < 1.0:
        raise ValueError(f"ema_decay must be in [0, 1), not {ema_decay}")
    grid = [int(v) for v in layer_grid] or [int(hidden_layers)]
    if min(grid) < 1 or len(set(grid)) != len(grid):
        raise ValueError(f"layer_grid must be distinct layer counts >= 1, not {list(layer_grid)}")
    tr = torch.from_numpy(train_idx)
    deadline = None if max_train_s is None else t_start + max_train_s
    search, chosen = [], None
    for layers in grid:
        net, member_val, epochs_run = _fit_members(
            torch, Xt, yt, tr, val_idx, k=k, layers=layers, width=width, ensemble=ensemble,
            seed=seed, lr=lr, batch_size=batch_size, max_epochs=max_epochs, patience=patience,
            ema_decay=ema_decay, progress=progress, label=f"train K={k} w={horizon_s:g}s"
            + (f" L={layers}" if len(grid) > 1 else "") + (" (fine-tuned)" if init_from
                                                           is not None else ""),
            deadline=deadline, init=None if init_from is None else init_from.net)
        with torch.no_grad():
            val = float(torch.mean((net(Xt[val_idx]) - yt[val_idx]) ** 2))
        search.append({"hidden_layers": layers, "val_mse": round(val, 8), "epochs": epochs_run})
        if chosen is None or val < chosen[1]:
            chosen = (net, val, member_val, epochs_run, layers)
    net, best, member_val, epochs_run, hidden_layers = chosen
    with torch.no_grad():
        pred_test = net(Xt[test_idx]).numpy() * y_scale
    test_mse = float(np.mean((pred_test - w.y[test_idx]) ** 2))
    best *= y_scale ** 2
    member_val = [v * y_scale ** 2 for v in member_val]
    for e in search:
        e["val_mse"] = round(e["val_mse"] * y_scale ** 2, 8)
    train_s = time.perf_counter() - t_start
    meta = {
        "format": FORMAT, "version": VERSION, "feature_set": feature_set,
        "target": target, "y_scale": y_scale,
        "features": list(FEATURE_SETS[feature_set]),
        "x_mean": x_mean.tolist(), "x_std": x_std.tolist(), "k": int(k),
        "hidden_layers": hidden_layers, "hidden_width": width, "horizon_s": float(horizon_s),
        "n_ahead": int(w.n_ahead), "dt_s": ds.dt_s, "scenario": ds.meta["scenario"],
        "ops": list(ds.meta["ops"]), "actions": list(ds.meta["actions"]),
        "data": {"path": str(ds.path), "fingerprint": ds.fingerprint(), "samples": len(ds),
                 "usable": n},
        "split": {"train": len(train_idx), "validation": len(val_idx), "test": n_test,
                  "seed": seed, "kind": SPLITS[split]},
        "test_mse": test_mse, "val_mse": float(best), "epochs": epochs_run,
        "ensemble": int(ensemble), "member_val_mse": [round(v, 8) for v in member_val],
        "batch_size": int(batch_size), "ema_decay": float(ema_decay),
        "train_s": round(train_s, 2),
    }
    if len(grid) > 1:
        meta["layer_search"] = search
    meta["operations"] = ops.to_json()
    folded = fold(net, x_mean, x_std)
    model = SlowdownModel(meta, net, folded, goals, None, ops)
    return TrainResult(model, test_mse, train_s, epochs_run, len(train_idx), n_test, int(k),
                       w.y[test_idx], pred_test)


#: a time target is learned in units of 10 s (the place action's order of magnitude)
Y_SCALE = {"mean_s": 1.0, "place_s": 10.0}

#: how the samples are divided 80/20 (and the 80 into 90/10 train/validation)
SPLITS = dict(zip(TRAIN_SPLITS, ("random by sample", "random by 60 s block of each recording"),
                  strict=True))
BLOCK_S = 60.0


def split_order(ds: Dataset, rows: np.ndarray, split: str, seed: int) -> np.ndarray:
    """A seeded order of the usable samples (``rows``: their dataset rows); the first 20% are
    the test set. "random" is the paper's split, by sample: at 10 Hz a test sample's neighbours
    0.1 s away are in the training set, so its test MSE also rewards interpolating between
    them. "blocked" shuffles whole 60 s stretches of each recording instead, which is closer to
    how the model meets a session it has not seen (a higher, more honest test MSE)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, not {split!r}")
    rng = np.random.default_rng(seed)
    if split == "random":
        return rng.permutation(len(rows))
    block = np.floor(ds.t_s[rows] / BLOCK_S).astype(np.int64)
    _, key = np.unique(np.stack([ds.run[rows], block], axis=1), axis=0, return_inverse=True)
    rank = rng.permutation(int(key.max()) + 1)[key.ravel()]
    return np.argsort(rank, kind="stable")


def _fit_members(torch, Xt, yt, tr, val_idx, *, k: int, layers: int, width: int,
                 ensemble: int, seed: int, label: str, init=None, **fit):
    """``ensemble`` networks of ``layers`` hidden layers from seeds ``seed + 7919 m``; returns
    (the network, or their mean, in eval mode; each member's best validation MSE; epochs run by
    the longest)."""
    from runtime.learning.network import EnsembleNet, SlowdownNet

    members, member_val, epochs_run = [], [], 0
    for m in range(ensemble):
        torch.manual_seed(seed + 7919 * m)
        net0 = SlowdownNet(Xt.shape[1], k, layers, width)
        if init is not None:
            net0.load_state_dict(init.state_dict())
        net, best, ep = _fit(torch, net0, Xt, yt, tr, val_idx,
                             label=label + (f" [{m + 1}/{ensemble}]" if ensemble > 1 else ""),
                             from_start=init is not None, **fit)
        members.append(net)
        member_val.append(best)
        epochs_run = max(epochs_run, ep)
    net = members[0] if ensemble == 1 else EnsembleNet(members)
    net.eval()
    return net, member_val, epochs_run


def _fit(torch, net, Xt, yt, tr, val_idx, *, lr: float, batch_size: int, max_epochs: int,
         patience: int, ema_decay: float, progress: bool, label: str, deadline: float | None,
         from_start: bool = False):
    """Adam + MSE with early stopping on the validation split; returns (best net, best
    validation MSE, epochs run). With ``ema_decay`` the network validated each epoch (and so
    the one returned) is the moving average of the weights, updated after every step. With
    ``from_start`` the network as given is scored first (fine-tuning: it may stay as it is)."""
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=5)
    loss_fn = torch.nn.MSELoss()
    avg = (AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(ema_decay), use_buffers=True)
           if ema_decay > 0 else None)
    scored = net if avg is None else avg.module
    best, best_state, bad, epochs_run = np.inf, None, 0, 0
    if from_start:
        scored.eval()
        with torch.no_grad():
            best = float(loss_fn(scored(Xt[val_idx]), yt[val_idx]))
        best_state = {kk: v.clone() for kk, v in scored.state_dict().items()}
    bar = None
    if progress:
        from runtime.progress import progress_bar

        bar = progress_bar(max_epochs, label, "epoch")
    for epoch in range(1, max_epochs + 1):
        epochs_run = epoch
        net.train()
        order = tr[torch.randperm(len(tr))]
        for i in range(0, len(order), batch_size):
            b = order[i:i + batch_size]
            if len(b) < 2:
                continue
            opt.zero_grad()
            loss = loss_fn(net(Xt[b]), yt[b])
            loss.backward()
            opt.step()
            if avg is not None:
                avg.update_parameters(net)
        scored.eval()
        with torch.no_grad():
            val = float(loss_fn(scored(Xt[val_idx]), yt[val_idx]))
        sched.step(val)
        if val < best - 1e-7:
            best, bad = val, 0
            best_state = {kk: v.clone() for kk, v in scored.state_dict().items()}
        else:
            bad += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(val_mse=f"{val:.2e}", best=f"{best:.2e}")
        if bad >= patience:
            break
        if deadline is not None and time.perf_counter() > deadline:
            break
    if bar is not None:
        bar.close()
    net.load_state_dict(best_state)
    net.eval()
    return net, float(best), epochs_run


def heatmap_png(actual: np.ndarray, predicted: np.ndarray, path: Path, title: str,
                target: str = "mean_s") -> None:
    """The paper's Fig. 5: density of (actual, predicted) target on the test set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.2, 3.6), dpi=120)
    hi = 1.0 if target == "mean_s" else float(np.percentile(actual, 99)) * 1.1
    label = "mean s" if target == "mean_s" else "time to the end of the place [s]"
    h = ax.hist2d(actual, predicted, bins=50, range=[[0, hi], [0, hi]], cmap="viridis", cmin=1)
    fig.colorbar(h[3], ax=ax, label="samples")
    ax.plot([0, hi], [0, hi], "w--", lw=0.8)
    ax.set_xlabel(f"actual {label}")
    ax.set_ylabel(f"predicted {label}")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def train_from_dataset(data_dir: str | Path | Dataset, cfg, out_dir: str | Path,
                       horizon_s: float | None = None, seed: int = 0, progress: bool = False,
                       k: int | None = None, hidden_layers: int | None = None,
                       goal_sigma_m: float = 0.1, ensemble: int | None = None,
                       split: str | None = None,
                       layer_grid: Sequence[int] | None = None,
                       ema_decay: float | None = None,
                       feature_set: str | None = None,
                       target: str | None = None,
                       goal_table: GoalTable | None = None, init_from=None) -> TrainResult:
    """Load a dataset, train, write the model directory (weights, metadata, heatmap).
    ``ensemble`` (default: the scenario's learning.ensemble) networks are trained from
    different seeds and the model predicts their mean. ``hidden_layers`` given and no
    ``layer_grid``: that count, no search; else the scenario's learning.layer_grid, if any.
    ``data_dir`` may also be a loaded :class:`Dataset` (a retraining's selection of recent and
    older data, runtime/learning/retrain.py)."""
    ds = data_dir if isinstance(data_dir, Dataset) else load_dataset(data_dir)
    lc = cfg.learning
    for what, v in (("features", feature_set or lc.features), ("target", target or lc.target)):
        if v == AUTO:
            raise ValueError(f"{cfg.source}: learning.{what}: 'auto' is chosen from the data by "
                             "runtime.learning.choice.train_for_cell, not here")
    if layer_grid is None:
        layer_grid = () if hidden_layers else lc.layer_grid
    res = train_model(ds, horizon_s=horizon_s or lc.horizon_s,
                      hidden_layers=hidden_layers or lc.hidden_layers, width=lc.hidden_width,
                      k=k, max_epochs=lc.max_epochs, batch_size=lc.batch_size,
                      lr=lc.learning_rate, patience=lc.patience, seed=seed,
                      goal_sigma_m=goal_sigma_m, progress=progress,
                      ensemble=ensemble or lc.ensemble, split=split or lc.split,
                      layer_grid=layer_grid,
                      ema_decay=lc.ema_decay if ema_decay is None else ema_decay,
                      feature_set=feature_set or lc.features, target=target or lc.target,
                      pick_m=cfg.robot.pick_position_m, goal_table=goal_table,
                      init_from=init_from)
    finish_model_dir(res, cfg, out_dir)
    return res


def finish_model_dir(res: TrainResult, cfg, out_dir: str | Path) -> Path:
    """Write a trained model's directory: weights, model.json and the test-set heatmap."""
    out = Path(out_dir)
    res.model.save(out)
    heatmap_png(res.test_actual, res.test_pred, out / "heatmap.png",
                f"{cfg.name}: K={res.k}, w={res.model.horizon_s:g} s, "
                + (f"test MSE={res.test_mse * 1e3:.2f}e-3" if res.model.target == "mean_s"
                 else f"target place_s, test MSE={res.test_mse:.2f} s^2"),
                res.model.target)
    return out
