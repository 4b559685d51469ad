"""A trained slowdown predictor on disk, and loading it for the runtime.

A model directory holds::

    model.safetensors   the SlowdownNet weights (safetensors: no pickle, nothing executes);
                        an ensemble of M networks stores them as members.0. ... members.M-1.
    model.json          metadata: format, feature order, normalization, K, horizon, layers,
                        the goal table, the scenario's operations and boxes, data fingerprint,
                        test MSE, training figures
    heatmap.png         actual vs predicted mean s on the test set (the paper's Fig. 5)

``SlowdownModel.load(dir, cfg)`` checks the metadata against the scenario (operations, boxes,
feature order) and the weights against the metadata, and names the file and the field of any
mismatch. A loaded model is immutable and self-contained, so the runtime can load a new one in
the background and swap it in at a task boundary.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.durable import replace_file
from runtime.jsonl import read_json
from runtime.learning.features import FEATURE_SETS, MOTION_EXTRA, PAPER_FEATURES, TARGETS
from runtime.learning.opmodel import OperationModel
from runtime.scheduling.base import GoalTable

FORMAT = "hrc-cell/slowdown-model"
VERSION = 1
WEIGHTS = "model.safetensors"
META = "model.json"


class ModelError(ValueError):
    def __init__(self, path: Path | str, field: str, message: str) -> None:
        self.path, self.field = str(path), field
        super().__init__(f"{path}: {field}: {message}")


@dataclass
class SlowdownModel:
    meta: dict
    net: object  # SlowdownNet (torch), kept for the reference implementation and re-export
    folded: object  # FoldedNet (numpy inference)
    goal_table: GoalTable
    path: Path | None = None
    operations: OperationModel | None = None  # learned from the buttons; None in old models

    @property
    def horizon_s(self) -> float:
        return float(self.meta["horizon_s"])

    @property
    def k(self) -> int:
        return int(self.meta["k"])

    @property
    def feature_set(self) -> str:
        """"paper" (the 12 inputs of the paper), "motion" or "ops" (runtime.learning.features)."""
        return self.meta.get("feature_set", "paper")

    @property
    def target(self) -> str:
        """"mean_s" (the paper's: higher is better) or "place_s" (seconds: lower is better)."""
        return self.meta.get("target", "mean_s")

    def score(self, pred: np.ndarray) -> np.ndarray:
        """Predictions as scores a scheduler maximizes: the mean s, or minus the time."""
        return pred if self.target == "mean_s" else -pred

    @property
    def t_op_default_s(self) -> float:
        """t_op_s to use when it is not known: its training mean (motion and ops sets)."""
        return float(self.meta["x_mean"][len(PAPER_FEATURES) + MOTION_EXTRA.index("t_op_s")])

    def predict(self, X: np.ndarray) -> np.ndarray:
        """The prediction for each row of X (n, features), numpy: the mean s over the horizon,
        or (target place_s) the time to the end of the place action in seconds."""
        return self.folded(X) * self._y_scale

    @property
    def _y_scale(self) -> float:
        return float(self.meta.get("y_scale", 1.0))

    def predict_torch(self, X: np.ndarray) -> np.ndarray:
        """The same prediction through torch (one call per batch; the paper's way)."""
        import torch

        x_mean = np.asarray(self.meta["x_mean"], dtype=np.float32)
        x_std = np.asarray(self.meta["x_std"], dtype=np.float32)
        with torch.no_grad():
            t = torch.from_numpy((np.asarray(X, dtype=np.float32) - x_mean) / x_std)
            return self.net(t).numpy() * self._y_scale

    # ------------------------------------------------------------------ files
    def save(self, directory: str | Path) -> Path:
        from safetensors.torch import save_file

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().contiguous() for k, v in self.net.state_dict().items()}
        # the weights first, whole (temporary file, fsync, rename), then model.json the same
        # way: a directory with a model.json has its weights, whenever the writer is killed
        tmp = d / (WEIGHTS + ".tmp")
        save_file(state, str(tmp))
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, d / WEIGHTS)
        meta = dict(self.meta)
        meta["goal_table"] = self.goal_table.to_json()
        replace_file(d / META, json.dumps(meta, indent=2) + "\n")
        self.path = d
        return d

    @classmethod
    def load(cls, directory: str | Path, cfg=None) -> SlowdownModel:
        """Load a model; with ``cfg`` (a CellConfig) check that it fits the scenario."""
        import torch
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        from runtime.learning.network import fold, make_net

        d = Path(directory)
        mp = d / META
        if not mp.exists():
            raise ModelError(mp, "(file)", "missing: not a model directory")
        meta = read_json(mp, ModelError)
        _check_meta(mp, meta)
        if cfg is not None:
            check_fits(mp, meta, cfg)
        wp = d / WEIGHTS
        if not wp.exists():
            raise ModelError(wp, "(file)", "missing weights file")
        try:
            state = load_file(str(wp))
        except (SafetensorError, OSError, ValueError) as e:
            raise ModelError(wp, "(file)", f"unreadable safetensors file: {e}") from None
        ensemble = meta.get("ensemble", 1)
        if not isinstance(ensemble, int) or ensemble < 1:
            raise ModelError(mp, "ensemble", f"must be a positive integer, not {ensemble!r}")
        net = make_net(len(meta["features"]), meta["k"], meta["hidden_layers"],
                       meta["hidden_width"], ensemble)
        expected = net.state_dict()
        for name, t in expected.items():
            if name not in state:
                raise ModelError(wp, name, "tensor missing (model built for other layers?)")
            if tuple(state[name].shape) != tuple(t.shape):
                raise ModelError(wp, name, f"shape {tuple(state[name].shape)} does not match "
                                 f"{tuple(t.shape)} from {META} (k={meta['k']}, "
                                 f"hidden_layers={meta['hidden_layers']})")
        extra = sorted(set(state) - set(expected))
        if extra:
            raise ModelError(wp, extra[0], "unexpected tensor (model built for other layers?)")
        net.load_state_dict({k: v.to(torch.float32) if v.is_floating_point() else v
                             for k, v in state.items()})
        net.eval()
        folded = fold(net, np.asarray(meta["x_mean"], dtype=float),
                      np.asarray(meta["x_std"], dtype=float))
        try:
            goals = GoalTable.from_json(meta["goal_table"])
        except (KeyError, TypeError, ValueError) as e:
            raise ModelError(mp, "goal_table", f"malformed goal table: {e}") from None
        ops = None
        if "operations" in meta:
            try:
                ops = OperationModel.from_json(meta["operations"])
            except (KeyError, TypeError, ValueError) as e:
                raise ModelError(mp, "operations", f"malformed operation model: {e}") from None
            if ops.names != goals.names:
                raise ModelError(mp, "operations.names",
                                 f"{list(ops.names)} differ from goal_table.names")
        if meta.get("feature_set") == "ops" and ops is None:
            raise ModelError(mp, "operations", "missing: the ops inputs are forecast by the "
                             "operations model stored with the network")
        return cls(meta, net, folded, goals, d, ops)


_META_FIELDS = {"format": str, "version": int, "features": list, "x_mean": list, "x_std": list,
                "k": int, "hidden_layers": int, "hidden_width": int, "horizon_s": (int, float),
                "ops": list, "actions": list, "scenario": str, "goal_table": dict}


def _check_meta(path: Path, meta: dict) -> None:
    if not isinstance(meta, dict):
        raise ModelError(path, "(root)", "expected a JSON object")
    for k, typ in _META_FIELDS.items():
        if k not in meta:
            raise ModelError(path, k, "missing field")
        if not isinstance(meta[k], typ) or isinstance(meta[k], bool):
            raise ModelError(path, k, f"wrong type {type(meta[k]).__name__}")
    if meta["format"] != FORMAT:
        raise ModelError(path, "format", f"expected {FORMAT!r}, got {meta['format']!r}")
    if meta["version"] != VERSION:
        raise ModelError(path, "version", f"unsupported version {meta['version']}")
    fs = meta.get("feature_set", "paper")
    if fs not in FEATURE_SETS:
        raise ModelError(path, "feature_set", f"unknown feature set {fs!r}; this runtime "
                         f"knows {', '.join(FEATURE_SETS)}")
    features = FEATURE_SETS[fs]
    tg = meta.get("target", "mean_s")
    if tg not in TARGETS:
        raise ModelError(path, "target", f"unknown target {tg!r}; this runtime knows "
                         f"{', '.join(TARGETS)}")
    ys = meta.get("y_scale", 1.0)
    if not isinstance(ys, int | float) or isinstance(ys, bool) or not ys > 0:
        raise ModelError(path, "y_scale", f"must be a positive number, not {ys!r}")
    if tuple(meta["features"]) != features:
        raise ModelError(path, "features", f"model was trained on {meta['features']}; this "
                         f"runtime feeds {list(features)} for feature set {fs!r}")
    for k in ("x_mean", "x_std"):
        if len(meta[k]) != len(features):
            raise ModelError(path, k, f"expected {len(features)} values, got {len(meta[k])}")
        _numbers(path, k, meta[k])
    if any(v <= 0 for v in meta["x_std"]):
        raise ModelError(path, "x_std", "standard deviations must be positive")
    for k in ("k", "hidden_layers", "hidden_width"):
        if meta[k] < (0 if k == "hidden_layers" else 1) or meta[k] > 4096:
            raise ModelError(path, k, f"out of range: {meta[k]}")
    if not 0 < meta["horizon_s"] < math.inf:
        raise ModelError(path, "horizon_s", f"must be a positive number, not {meta['horizon_s']}")
    for k in ("ops", "actions"):
        if not all(isinstance(v, str) for v in meta[k]):
            raise ModelError(path, k, "expected a list of names")
    g = meta["goal_table"]
    for k in ("names", "mu_m", "sigma_m"):
        if k not in g:
            raise ModelError(path, f"goal_table.{k}", "missing field")
    names = g["names"]
    if not isinstance(names, list) or not all(isinstance(v, str) for v in names):
        raise ModelError(path, "goal_table.names", "expected a list of names")
    mu, sigma = g["mu_m"], g["sigma_m"]
    if not isinstance(mu, list) or len(mu) != len(names) or not all(
            isinstance(row, list) and len(row) == 3 for row in mu):
        raise ModelError(path, "goal_table.mu_m", f"expected {len(names)}x3 values")
    for j, row in enumerate(mu):
        _numbers(path, f"goal_table.mu_m[{j}]", row)
    if not isinstance(sigma, list) or len(sigma) != len(names):
        raise ModelError(path, "goal_table.sigma_m", f"expected {len(names)} values")
    _numbers(path, "goal_table.sigma_m", sigma)


def _numbers(path: Path, field: str, values: list) -> None:
    """Every value a finite number (not a bool, not a string...)."""
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ModelError(path, f"{field}[{i}]", f"expected a finite number, got {v!r}")


def check_fits(path: Path | str, meta: dict, cfg) -> None:
    """The model must have been trained for this cell's operations and boxes."""
    ops = [a.button for a in cfg.human.areas]
    if meta["ops"] != ops:
        raise ModelError(path, "ops", f"model knows operations {meta['ops']}, scenario "
                         f"{cfg.name!r} ({cfg.source}) has {ops}")
    actions = [b.name for b in cfg.robot.boxes]
    if meta["actions"] != actions:
        raise ModelError(path, "actions", f"model knows boxes {meta['actions']}, scenario "
                         f"{cfg.name!r} ({cfg.source}) has {actions}")
