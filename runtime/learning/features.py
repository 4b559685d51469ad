"""From recorded samples to the network's inputs and targets (paper Sec. IV-A).

Inputs, in this order (``FEATURES``): x_r (3), x_h (3), g_r (3), g_h.mu (3) = 12 values.
Target: y(t) = mean of s over the N+1 samples t, t+dt, ..., t+N*dt with N = round(w / dt)
(Eq. 5). A window never crosses a run boundary or a gap in the recording; samples without a
fresh human estimate or before the first operation button are not used as inputs (their s
still counts inside other samples' windows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.dataset import Dataset, DatasetError
from runtime.scheduling.base import GoalTable

FEATURES = ("x_r_x", "x_r_y", "x_r_z", "x_h_x", "x_h_y", "x_h_z",
            "g_r_x", "g_r_y", "g_r_z", "g_h_x", "g_h_y", "g_h_z")


def goal_table_from_dataset(ds: Dataset, sigma_m: float = 0.1) -> GoalTable:
    """mu_j = mean human position during operation j (the paper's real cell), sigma_j given."""
    ops = list(ds.meta["ops"])
    mu = np.zeros((len(ops), 3))
    ok = ~np.isnan(ds.x_h).any(axis=1)
    for j, name in enumerate(ops):
        m = ok & (ds.h_op == j)
        if not m.any():
            raise DatasetError(ds.path, f"ops[{j}]",
                               f"operation {name!r} never occurs with a human estimate; "
                               "collect longer or check the buttons")
        mu[j] = ds.x_h[m].mean(axis=0)
    return GoalTable(tuple(ops), mu, np.full(len(ops), float(sigma_m)))


def segments(ds: Dataset) -> list[tuple[int, int]]:
    """[start, end) index ranges of contiguous recording (same run, no time gap)."""
    n = len(ds)
    if n == 0:
        return []
    brk = np.flatnonzero((np.diff(ds.run) != 0) | (np.diff(ds.t_s) > 1.5 * ds.dt_s)
                         | (np.diff(ds.t_s) <= 0)) + 1
    edges = np.concatenate([[0], brk, [n]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def window_mean(s: np.ndarray, n_ahead: int) -> np.ndarray:
    """y[i] = mean(s[i : i + n_ahead + 1]); the last n_ahead entries are nan."""
    c = np.concatenate([[0.0], np.cumsum(s, dtype=float)])
    y = np.full(len(s), np.nan)
    m = len(s) - n_ahead
    if m > 0:
        y[:m] = (c[n_ahead + 1:n_ahead + 1 + m] - c[:m]) / (n_ahead + 1)
    return y


@dataclass
class Windowed:
    X: np.ndarray  # (m, 12)
    y: np.ndarray  # (m,)
    index: np.ndarray  # (m,) row of each sample in the dataset
    n_ahead: int


def build_features(ds: Dataset, goals: GoalTable, horizon_s: float) -> Windowed:
    n_ahead = max(1, round(horizon_s / ds.dt_s))
    y = np.full(len(ds), np.nan)
    for a, b in segments(ds):
        y[a:b] = window_mean(ds.s[a:b], n_ahead)
    use = ~np.isnan(y) & ~np.isnan(ds.x_h).any(axis=1) & (ds.h_op >= 0)
    use &= ds.h_op < len(goals.names)
    idx = np.flatnonzero(use)
    if idx.size == 0:
        raise DatasetError(ds.path, "samples",
                           f"no sample has a full {horizon_s:g} s window with a human estimate "
                           "and a known operation; the recording is too short")
    X = np.concatenate([ds.x_r[idx], ds.x_h[idx], ds.g_r[idx], goals.mu[ds.h_op[idx]]], axis=1)
    return Windowed(X.astype(np.float32), y[idx].astype(np.float32), idx, n_ahead)


def decision_features(x_r: np.ndarray, x_h: np.ndarray, g_r: np.ndarray,
                      g_h: np.ndarray) -> np.ndarray:
    """Stack inputs for several candidates: every argument (3,) or (n, 3) -> (n, 12)."""
    parts = [np.atleast_2d(np.asarray(v, dtype=np.float32)) for v in (x_r, x_h, g_r, g_h)]
    n = max(p.shape[0] for p in parts)
    return np.concatenate([np.broadcast_to(p, (n, 3)) for p in parts], axis=1)
