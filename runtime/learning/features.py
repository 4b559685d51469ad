"""From recorded samples to the network's inputs and targets (paper Sec. IV-A).

Three feature sets (``FEATURE_SETS``, chosen by ``learning.features`` / ``train --features``):

- ``"paper"``, the paper's 12 inputs in this order: x_r (3), x_h (3), g_r (3), g_h.mu (3).
- ``"motion"``: the same 12, then what says where the operator is *going*, which the paper's
  inputs only hint at:

  - ``v_h_x, v_h_y``: the operator's horizontal velocity [m/s], the finite difference
    (x_h(t) - x_h(t - L dt)) / (L dt) over the 10 Hz sample grid with L = ``VELOCITY_LAG``
    (0.5 s: long enough to average out the tracker's jitter, short enough to follow a walk
    starting). Absent when either reading is missing (no fresh estimate), when the two are not
    L samples apart on the grid (a gap, a run boundary): such samples are not used for training,
    and a decision without it takes the operator to be standing (v = 0) and says so.
  - ``t_op_s``: the time already spent in the current operation [s] (since its button), capped
    at ``T_OP_CAP_S``. With the goal it says whether the operator is still walking there or
    will soon move on. Absent before the first change of operation of a recording (the
    recording starts part-way through one); a decision without it uses the training mean.

  The live side computes both from the same 10 Hz samples it records (:class:`HumanHistory`,
  and the controller's time since the last button), so training and decisions see the same
  definition.

- ``"ops"``: the motion set's 15, then what the operations model (runtime/learning/opmodel.py,
  learned from the button presses of the training data and stored in model.json) forecasts
  from the current operation and the time already spent in it (:func:`ops_forecast`):

  - ``f_h_x, f_h_y``: where the operator's goal is expected to be when the place action that
    starts now ends, ``OPS_AHEAD_TASKS`` robot tasks (the model's ``task_s``) ahead: the
    current goal's mu weighted by the probability that the operation lasts that long given
    the time already spent in it (from the learned durations), the next goals' mu weighted by
    the transition row for the rest.
  - ``t_left_s``: the expected time left in the current operation [s]: the mean of the learned
    durations longer than the time spent, minus it (0 when none is longer), capped at
    ``T_OP_CAP_S``.

  They change whenever the operations model does (a retraining's trained candidate forecasts
  with its training data's). Measured (bench/ops_habits.py, paper-real, 180 min of data): a new
  operations model under the old weights after the habits change fitted the changed cell 4x
  worse (held-out MSE 33 against 8.6 s^2), so a retraining's untrained candidate keeps the
  running model's (runtime/learning/retrain.py); greedy with ops models as fast as with motion
  models on paper-real and paper-real-calm (15.6 / 16.5 s per task, 20 runs). A recording uses
  h_op and the time in the operation as the motion set does, with the operations model
  learned from that recording; a decision uses the model's stored one with the same operation
  and time (``model_inputs``): the same numbers for the same state.

Two targets (``TARGETS``, ``learning.target`` / ``train --target``):

- ``"mean_s"``, the paper's (Eq. 5): y(t) = mean of s over the N+1 samples t, t+dt, ...,
  t+N*dt with N = round(w / dt). A window never crosses a run boundary or a gap in the
  recording; samples without a fresh human estimate or before the first operation button are
  not used as inputs (their s still counts inside other samples' windows). Higher is better.
- ``"place_s"``: the time [s] from the sample until the running place action ends (the robot
  back above the pick point after the box), for the samples of place actions (g_r a box). It is
  what a decision costs, slowdowns and stops included, where the mean over a fixed window
  ``w`` is a proxy for it: a window shorter than a slowed-down place misses its end, a longer
  one mixes in the next pick. Lower is better; the schedulers use minus it as the score.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from runtime.dataset import Dataset, DatasetError
from runtime.scheduling.base import GoalTable

PAPER_FEATURES = ("x_r_x", "x_r_y", "x_r_z", "x_h_x", "x_h_y", "x_h_z",
                  "g_r_x", "g_r_y", "g_r_z", "g_h_x", "g_h_y", "g_h_z")
MOTION_EXTRA = ("v_h_x", "v_h_y", "t_op_s")
OPS_EXTRA = ("f_h_x", "f_h_y", "t_left_s")
FEATURE_SETS = {"paper": PAPER_FEATURES, "motion": PAPER_FEATURES + MOTION_EXTRA,
                "ops": PAPER_FEATURES + MOTION_EXTRA + OPS_EXTRA}
FEATURES = PAPER_FEATURES  # the paper's inputs (models without a feature_set have these)
TARGETS = ("mean_s", "place_s")
PLACE_END_TOL_M = 0.02  # the place action ends when the TCP is back this close to its start
VELOCITY_LAG = 5  # samples: the velocity is taken over 0.5 s at 10 Hz
T_OP_CAP_S = 120.0
OPS_AHEAD_TASKS = 0.5  # the ops set's goal forecast: half a robot task ahead (a place's end)
OPS_TIE_S = 0.05  # a duration counts as longer than the time spent when by more than this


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


def human_velocity(ds: Dataset, lag: int = VELOCITY_LAG) -> np.ndarray:
    """(n, 2) horizontal operator velocity [m/s] at every sample (see the module docstring);
    nan where it is absent."""
    v = np.full((len(ds), 2), np.nan)
    dt = ds.dt_s
    for a, b in segments(ds):
        if b - a <= lag:
            continue
        x, t = ds.x_h[a:b, :2], ds.t_s[a:b]
        span = t[lag:] - t[:-lag]
        d = (x[lag:] - x[:-lag]) / span[:, None]
        on_grid = np.abs(span - lag * dt) < 0.5 * dt
        d[~on_grid] = np.nan
        v[a + lag:b] = d  # nan propagates where either reading is missing
    return v


def op_elapsed(ds: Dataset, cap_s: float = T_OP_CAP_S) -> np.ndarray:
    """(n,) time since the current operation began [s] (its first sample after a change of
    h_op within a contiguous recording), capped at ``cap_s``; nan before the first change."""
    out = np.full(len(ds), np.nan)
    for a, b in segments(ds):
        op, t = ds.h_op[a:b], ds.t_s[a:b]
        change = np.flatnonzero(np.diff(op) != 0) + 1
        if change.size == 0:
            continue
        # index of the last change at or before each sample
        last = np.full(b - a, -1)
        last[change] = change
        last = np.maximum.accumulate(last)
        ok = last >= 0
        out[a:b][ok] = np.minimum(t[ok] - t[last[ok]], cap_s)
    return out


def ops_forecast(operations, mu: np.ndarray, op, elapsed_s) -> np.ndarray:
    """(n, 3) the ops set's inputs f_h_x, f_h_y, t_left_s (see the module docstring) for
    operators in operations ``op`` ((n,) ints, or one) for ``elapsed_s`` ((n,) seconds, capped
    as the motion set's t_op_s) already; ``operations`` an OperationModel, ``mu`` (J, 3) the
    goal table's means. The same function on a recording and for a decision."""
    op = np.atleast_1d(np.asarray(op, dtype=np.int64))
    e = np.broadcast_to(np.atleast_1d(np.asarray(elapsed_s, dtype=float)), op.shape)
    mu = np.asarray(mu, dtype=float)
    task_s = float(operations.task_s)
    ahead = OPS_AHEAD_TASKS * task_s if np.isfinite(task_s) and task_s > 0 else 0.0
    p_stay = np.zeros(len(op))
    t_left = np.zeros(len(op))
    for j in np.unique(op):
        m = op == j
        d = np.asarray(operations.durations_s[j], dtype=float)  # sorted
        if len(d) == 0:
            continue
        tail = np.concatenate([np.cumsum(d[::-1])[::-1], [0.0]])  # tail[i] = sum(d[i:])
        # the durations longer than e: by more than half a sample, so that the float noise
        # of times on the 10 Hz grid (durations and elapsed times both on it) decides nothing
        i0 = np.searchsorted(d, e[m] + OPS_TIE_S, side="right")
        longer = len(d) - i0
        i1 = np.searchsorted(d, e[m] + ahead + OPS_TIE_S, side="right")
        with np.errstate(invalid="ignore", divide="ignore"):
            p_stay[m] = np.where(longer > 0, (len(d) - i1) / np.maximum(longer, 1), 0.0)
            t_left[m] = np.where(longer > 0, tail[i0] / np.maximum(longer, 1) - e[m], 0.0)
    nxt = np.asarray(operations.transitions, dtype=float)[op] @ mu[:, :2]
    f = p_stay[:, None] * mu[op, :2] + (1.0 - p_stay[:, None]) * nxt
    return np.concatenate([f, np.clip(t_left, 0.0, T_OP_CAP_S)[:, None]], axis=1)


def at_box(g_r: np.ndarray, pick_m) -> np.ndarray:
    """(n,) bool: the robot's goal g_r is a box, not the pick point (a place motion)."""
    return np.linalg.norm(np.asarray(g_r) - np.asarray(pick_m, dtype=float), axis=1) > 1e-3


def place_time_remaining(ds: Dataset, pick_m, tol_m: float = PLACE_END_TOL_M) -> np.ndarray:
    """(n,) for the samples of a place action (g_r a box, not ``pick_m``): the time [s] until
    the action ends, i.e. the first later sample, after g_r went back to the pick point, whose
    TCP is within ``tol_m`` of where the action started (above the pick point); nan for the
    other samples and for actions the recording does not see to their end."""
    out = np.full(len(ds), np.nan)
    pick = np.asarray(pick_m, dtype=float)
    for a, b in segments(ds):
        box = at_box(ds.g_r[a:b], pick)
        x, t = ds.x_r[a:b], ds.t_s[a:b]
        starts = np.flatnonzero(box & ~np.concatenate([[False], box[:-1]]))
        for i in starts:
            j = i + int(np.argmin(box[i:])) if not box[i:].all() else b - a
            if j >= b - a:
                continue  # the recording ends during the action
            back = np.flatnonzero(np.linalg.norm(x[j:] - x[i], axis=1) <= tol_m)
            if back.size == 0:
                continue
            out[a + i:a + j] = t[j + back[0]] - t[i:j]
    return out


def build_features(ds: Dataset, goals: GoalTable, horizon_s: float,
                   feature_set: str = "paper", target: str = "mean_s",
                   pick_m=None, operations=None) -> Windowed:
    """Inputs and targets of every usable sample (see the module docstring); ``pick_m`` (the
    cell's pick point) is needed for the ``place_s`` target, ``operations`` (the
    OperationModel learned from the training data, or a model's stored one) for the ``ops``
    inputs."""
    if feature_set not in FEATURE_SETS:
        raise ValueError(f"feature set must be one of {', '.join(FEATURE_SETS)}, not "
                         f"{feature_set!r}")
    if target not in TARGETS:
        raise ValueError(f"target must be one of {', '.join(TARGETS)}, not {target!r}")
    if feature_set == "ops" and operations is None:
        raise ValueError("the ops inputs need the operations model (learned from the buttons)")
    n_ahead = max(1, round(horizon_s / ds.dt_s))
    if target == "place_s":
        if pick_m is None:
            raise ValueError("the place_s target needs the cell's pick point")
        y = place_time_remaining(ds, pick_m)
    else:
        y = np.full(len(ds), np.nan)
        for a, b in segments(ds):
            y[a:b] = window_mean(ds.s[a:b], n_ahead)
    use = ~np.isnan(y) & ~np.isnan(ds.x_h).any(axis=1) & (ds.h_op >= 0)
    use &= ds.h_op < len(goals.names)
    if ds.g_h is not None:
        use &= ~np.isnan(ds.g_h).any(axis=1)
    extra = None
    if feature_set in ("motion", "ops"):
        extra = np.concatenate([human_velocity(ds), op_elapsed(ds)[:, None]], axis=1)
        use &= ~np.isnan(extra).any(axis=1)
        if feature_set == "ops":
            fc = np.full((len(ds), len(OPS_EXTRA)), np.nan)
            ok = use & (ds.h_op >= 0)
            fc[ok] = ops_forecast(operations, goals.mu, ds.h_op[ok], extra[ok, 2])
            extra = np.concatenate([extra, fc], axis=1)
    idx = np.flatnonzero(use)
    if idx.size == 0:
        raise DatasetError(ds.path, "samples",
                           (f"no sample has a full {horizon_s:g} s window" if target == "mean_s"
                            else "no place action is recorded to its end")
                           + " with a human estimate and a known operation; the recording is "
                           "too short")
    g_h = goals.mu[ds.h_op[idx]] if ds.g_h is None else ds.g_h[idx]
    parts = [ds.x_r[idx], ds.x_h[idx], ds.g_r[idx], g_h]
    if extra is not None:
        parts.append(extra[idx])
    X = np.concatenate(parts, axis=1)
    return Windowed(X.astype(np.float32), y[idx].astype(np.float32), idx, n_ahead)


def decision_features(x_r: np.ndarray, x_h: np.ndarray, g_r: np.ndarray,
                      g_h: np.ndarray, extra: np.ndarray | None = None) -> np.ndarray:
    """Stack inputs for several candidates: every argument (3,) or (n, 3) -> (n, 12); with
    ``extra`` ((m,) or (n, m): the motion set's v_h_x, v_h_y, t_op_s) -> (n, 12 + m)."""
    parts = [np.atleast_2d(np.asarray(v, dtype=np.float32)) for v in (x_r, x_h, g_r, g_h)]
    n = max(p.shape[0] for p in parts)
    cols = [np.broadcast_to(p, (n, 3)) for p in parts]
    if extra is not None:
        e = np.atleast_2d(np.asarray(extra, dtype=np.float32))
        cols.append(np.broadcast_to(e, (n, e.shape[1])))
    return np.concatenate(cols, axis=1)


def model_inputs(model, x_r: np.ndarray, x_h: np.ndarray, g_r: np.ndarray, g_h: np.ndarray,
                 v_h: np.ndarray | None = None,
                 t_op_s: float | None = None, h_op=None) -> tuple[np.ndarray, list[str]]:
    """The inputs ``model`` was trained on, for candidates ``g_r`` ((n, 3)), and the
    substitutes used (sentences; empty when every input was observed). A model of the paper's
    set ignores ``v_h`` and ``t_op_s``. The ops set forecasts from the model's stored
    operations model for operation ``h_op`` (an int, or (n,) ints; None: the operation whose
    goal mu is ``g_h``, which is how every caller forms g_h)."""
    if getattr(model, "feature_set", "paper") == "paper":
        return decision_features(x_r, x_h, g_r, g_h), []
    notes = []
    if v_h is None:
        v_h = (0.0, 0.0)
        notes.append("operator velocity unknown: taken as standing")
    if t_op_s is None:
        t_op_s = model.t_op_default_s
        notes.append("time in the operation unknown: the training mean used")
    t_op = min(float(t_op_s), T_OP_CAP_S)
    extra = np.array([v_h[0], v_h[1], t_op], dtype=np.float32)
    if model.feature_set == "ops":
        mu = np.asarray(model.goal_table.mu, dtype=float)
        if h_op is None:  # g_h is mu[h_op]: the goal nearest to it
            gh = np.atleast_2d(np.asarray(g_h, dtype=float))
            h_op = np.argmin(((gh[:, None, :] - mu[None, :, :]) ** 2).sum(axis=2), axis=1)
        op = np.atleast_1d(np.asarray(h_op, dtype=np.int64))
        fc = ops_forecast(model.operations, mu, op, np.full(len(op), t_op))
        extra = np.concatenate([np.broadcast_to(extra, (len(op), 3)), fc], axis=1)
    return decision_features(x_r, x_h, g_r, g_h, extra), notes


def future_inputs(model, x_r: np.ndarray, x_h: np.ndarray, g_r: np.ndarray,
                  g_h: np.ndarray) -> np.ndarray:
    """The inputs ``model`` was trained on for a future task of a lookahead (Monte Carlo's
    rollout steps): the operator working at the goal ``g_h`` (x_h drawn around it), standing,
    and (motion set) the time in the operation its training mean. Arguments as
    :func:`decision_features`."""
    if getattr(model, "feature_set", "paper") == "paper":
        return decision_features(x_r, x_h, g_r, g_h)
    return model_inputs(model, x_r, x_h, g_r, g_h, (0.0, 0.0), model.t_op_default_s)[0]


class HumanHistory:
    """The last ``lag + 1`` samples of x_h on the 10 Hz grid, live: the velocity the motion
    features use, defined as :func:`human_velocity` defines it on a recording."""

    def __init__(self, dt_s: float, lag: int = VELOCITY_LAG) -> None:
        self.dt_s, self.lag = float(dt_s), int(lag)
        self._buf: deque[tuple[float, np.ndarray | None]] = deque(maxlen=self.lag + 1)

    def push(self, t_s: float, x_h: np.ndarray | None) -> None:
        """One sample as recorded (``None``: no fresh estimate)."""
        self._buf.append((float(t_s), None if x_h is None else np.asarray(x_h, float).copy()))

    def clear(self) -> None:
        """A gap (run boundary, pause): the next velocity needs ``lag`` new samples."""
        self._buf.clear()

    def velocity(self) -> np.ndarray | None:
        """(2,) horizontal velocity [m/s] over the last ``lag`` samples, or None (absent)."""
        if len(self._buf) <= self.lag:
            return None
        (t0, a), (t1, b) = self._buf[0], self._buf[-1]
        if a is None or b is None or abs((t1 - t0) - self.lag * self.dt_s) >= 0.5 * self.dt_s:
            return None
        return (b[:2] - a[:2]) / (t1 - t0)

    def velocity_at(self, t_s: float, x_h: np.ndarray | None) -> np.ndarray | None:
        """The velocity the recording will have at the sample ``(t_s, x_h)`` that is not pushed
        yet (a decision in the tick before its sample is recorded): what the model was trained
        with at that row. When ``t_s`` is no sample time after the last one (already pushed,
        or between the grid's samples), the last sample's :meth:`velocity`."""
        if not self._buf or t_s - self._buf[-1][0] < 0.5 * self.dt_s:
            return self.velocity()
        if len(self._buf) < self.lag:
            return None
        t0, a = self._buf[-self.lag]
        if a is None or x_h is None or abs((t_s - t0) - self.lag * self.dt_s) >= 0.5 * self.dt_s:
            return None
        return (np.asarray(x_h, float)[:2] - a[:2]) / (t_s - t0)
