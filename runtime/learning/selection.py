"""What a retraining learns from: the data selected from the cell's datasets, the human
goals, and whether the recent data show the same cell (runtime/learning/retrain.py runs it).

Data (:func:`select_data`), from the cell's live dataset (the one the running session
records into) and older datasets (by default those the running model was trained on):

- **held out**: the last ``holdout_min`` minutes of the live dataset, blocked in time: the
  candidate never sees them (nor the ``horizon`` before them, so no training window reaches
  into them; each part is its own dataset, so no target looks across). Both the candidate and
  the running model are scored there: the MSE of the model's prediction (the mean s over its
  horizon, or the place action's remaining time, as the model was trained) against what the
  cell did, on the samples of place motions (g_r at a box: the states a decision is about);
- **recent**: the ``recent_min`` minutes before that (after a drift alarm: from the first
  decision the alarm's window checked, so the recent data are those the model failed on),
  every sample at weight 1;
- **older**: everything else (the live dataset before the recent window, then the older
  datasets), in whole blocks of ``block_min`` minutes drawn at random (seeded) until they
  amount to ``older_share`` x the recent samples. Each older sample thus weighs
  ``older_share x recent / older`` (at most 1) against a recent one: the candidate learns
  what the cell does now, and keeps seeing the states the recent data do not cover (the boxes
  greedy did not choose).
  After a drift alarm the learner asks for ``older_share`` 0 (the older data are of the cell
  before the change), and checks whether the data show the same cell (:func:`same_cell`: the
  safety's response to the robot-human distance and the operator's areas as they were, as
  when the operator's habits or a box changed); when they do, ``older_share_same_cell`` is
  taken instead (the station's ``drift_older_share_same_cell``, 0 by default: README,
  "Continuous learning"). The check and the share taken are in the lineage
  (``data.same_cell``) and in the decision the operator sees (:func:`describe_same_cell`).

The human goals (the goal table, g_h = mu[h_op]) are those of the recent data (an operation
they do not have keeps the parent's), for every training sample: after the operator's areas
moved, a mean over old and new positions would be neither. With ``older_goals`` "own" the
older samples keep the goals of their own time instead (each drawn block's operations' mean
places, ``Dataset.g_h``), and the areas no longer decide :func:`same_cell`; measured no
better (README), so "recent" is the default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.dataset import Dataset
from runtime.learning.features import segments


class RetrainError(ValueError):
    """A retraining that cannot be done as asked (not enough data, data of another cell)."""


@dataclass
class Selection:
    train: Dataset
    holdout: Dataset
    lineage: dict  # sources, weighting, held-out range
    recent: Dataset | None = None  # the recent part of ``train``
    older_pool: list[tuple[Dataset, np.ndarray]] = field(default_factory=list)  # all older rows
    goals: object = None  # with own goals: the recent data's goal table (GoalTable)
    seen: list[str] = field(default_factory=list)  #   and the operations they have


def _rows_per_min(ds: Dataset) -> int:
    return int(round(60.0 / ds.dt_s))


def _subset(parts: list[tuple[Dataset, np.ndarray]], path: Path, meta: dict,
            g_h: list[np.ndarray] | None = None) -> Dataset:
    """One dataset of the given rows of several, each contiguous stretch its own run (so no
    learning window bridges two stretches); ``g_h``: each part's human goal per row."""
    cols = {k: [] for k in ("run", "t_s", "x_r", "x_h", "g_r", "h_op", "s")}
    goals: list[np.ndarray] = []
    run = 0
    for i, (ds, rows) in enumerate(parts):
        if len(rows) == 0:
            continue
        for a, b in _chunks(ds, rows):
            idx = rows[a:b]
            cols["run"].append(np.full(len(idx), run, dtype=int))
            run += 1
            for k in ("t_s", "x_r", "x_h", "g_r", "h_op", "s"):
                cols[k].append(getattr(ds, k)[idx])
            if g_h is not None:
                goals.append(g_h[i][a:b])
    if not cols["run"]:
        raise RetrainError(f"{path}: no samples selected")
    return Dataset(path, dict(meta), *(np.concatenate(cols[k]) for k in
                                       ("run", "t_s", "x_r", "x_h", "g_r", "h_op", "s")),
                   g_h=np.concatenate(goals) if g_h is not None else None)


def goals_of(ds: Dataset, rows: np.ndarray, fallback, sigma_m: float = 0.1):
    """The human goals in ``rows`` of ``ds``: each operation's mean human position there, or
    ``fallback``'s (a GoalTable) for an operation they do not have; and the operations seen."""
    from runtime.scheduling.base import GoalTable

    ops = list(fallback.names)
    mu = np.array(fallback.mu, dtype=float).copy()
    xh, op = ds.x_h[rows], ds.h_op[rows]
    ok = ~np.isnan(xh).any(axis=1)
    seen = []
    for j in range(len(ops)):
        m = ok & (op == j)
        if m.any():
            mu[j] = xh[m].mean(axis=0)
            seen.append(ops[j])
    return GoalTable(tuple(ops), mu, np.full(len(ops), float(sigma_m))), seen


def _goal_rows(ds: Dataset, rows: np.ndarray, table) -> np.ndarray:
    """mu[h_op] of each row (nan where the operation is unknown)."""
    op = ds.h_op[rows]
    ok = (op >= 0) & (op < len(table.names))
    out = np.full((len(rows), 3), np.nan)
    out[ok] = np.asarray(table.mu, dtype=float)[op[ok]]
    return out


def _chunks(ds: Dataset, rows: np.ndarray) -> list[tuple[int, int]]:
    """[a, b) positions in ``rows`` of runs of consecutive rows of one recording segment."""
    if len(rows) == 0:
        return []
    seg_id = np.zeros(len(ds), dtype=int)
    for k, (a, b) in enumerate(segments(ds)):
        seg_id[a:b] = k
    brk = np.flatnonzero((np.diff(rows) != 1) | (np.diff(seg_id[rows]) != 0)) + 1
    edges = np.concatenate([[0], brk, [len(rows)]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _ranges(ds: Dataset, rows: np.ndarray) -> list[list]:
    """[run, t_from_s, t_to_s] of each contiguous stretch of ``rows``."""
    return [[int(ds.run[rows[a]]), round(float(ds.t_s[rows[a]]), 3),
             round(float(ds.t_s[rows[b - 1]]), 3)] for a, b in _chunks(ds, rows)]


def select_data(live: Dataset, older: list[Dataset], *, recent_min: float, holdout_min: float,
                older_share: float, block_min: float, horizon_s: float, seed: int,
                min_recent_min: float = 2.0, own_goals=None) -> Selection:
    """The held-out, recent and older data of a retraining (module doc). ``own_goals`` (the
    running model's GoalTable): the recent samples take the recent data's goals, each older
    block its own (an operation a part does not have: ``own_goals``'), in ``train.g_h``;
    None: no per-sample goals (the caller gives one table for all)."""
    rpm = _rows_per_min(live)
    n = len(live)
    h = int(round(holdout_min * rpm))
    gap = int(round(horizon_s / live.dt_s))
    r = int(round(recent_min * rpm))
    if h < rpm:
        raise RetrainError(f"holdout_min must be at least 1 minute, not {holdout_min}")
    if n - h - gap < min_recent_min * rpm:
        raise RetrainError(f"{live.path}: {n / rpm:.1f} min of data; a retraining needs "
                           f"{holdout_min:g} min held out and at least {min_recent_min:g} min "
                           "before them")
    hold_rows = np.arange(n - h, n)
    rec_end = n - h - gap
    rec_rows = np.arange(max(0, rec_end - r), rec_end)
    if len(rec_rows) < min_recent_min * rpm:
        raise RetrainError(f"{live.path}: only {len(rec_rows) / rpm:.1f} min of recent data "
                           f"(need {min_recent_min:g})")
    # older data in whole blocks, drawn until they amount to older_share x the recent ones
    blocks: list[tuple[int, np.ndarray]] = []
    pools = [(live, np.arange(0, int(rec_rows[0])))] + [(d, np.arange(len(d))) for d in older]
    bl = max(1, int(round(block_min * rpm)))
    for k, (ds, rows) in enumerate(pools):
        for a, b in _chunks(ds, rows):
            for s0 in range(a, b, bl):
                blocks.append((k, rows[s0:min(b, s0 + bl)]))
    total_old = sum(len(b) for _, b in blocks)
    want = int(older_share * len(rec_rows))
    rng = np.random.default_rng(seed)
    chosen: dict[int, list[np.ndarray]] = {}
    got = 0
    for i in rng.permutation(len(blocks)):
        if got >= want:
            break
        k, b = blocks[i]
        chosen.setdefault(k, []).append(b)
        got += len(b)
    parts = [(live, rec_rows)]
    part_goals: list[np.ndarray] = []
    goals, seen = None, []
    if own_goals is not None:
        goals, seen = goals_of(live, rec_rows, own_goals)
        part_goals.append(_goal_rows(live, rec_rows, goals))
    sources = [{"path": str(live.path), "fingerprint": live.fingerprint(), "role": "recent",
                "samples": int(len(rec_rows)), "weight": 1.0,
                "ranges": _ranges(live, rec_rows)}]
    for k, (ds, _) in enumerate(pools):
        if k not in chosen:
            continue
        cat = np.concatenate(chosen[k])
        order = np.argsort(cat, kind="stable")
        rows = cat[order]
        parts.append((ds, rows))
        if own_goals is not None:  # each block the goals of its own time
            g = np.concatenate([_goal_rows(ds, b, goals_of(ds, b, own_goals)[0])
                                for b in chosen[k]])
            part_goals.append(g[order])
        sources.append({"path": str(ds.path), "fingerprint": ds.fingerprint(),
                        "role": "older", "samples": int(len(rows)),
                        "ranges": _ranges(ds, rows)})
    w_old = min(1.0, got / total_old) if total_old else 0.0
    for s in sources[1:]:
        s["weight"] = round(w_old, 4)
    train = _subset(parts, live.path, live.meta, part_goals if own_goals is not None else None)
    holdout = _subset([(live, hold_rows)], live.path, live.meta)
    recent = _subset([(live, rec_rows)], live.path, live.meta)
    lineage = {
        "sources": sources,
        "weighting": (f"recent {len(rec_rows) / rpm:.1f} min at weight 1; older data in "
                      f"{block_min:g} min blocks, {got / rpm:.1f} of {total_old / rpm:.1f} min "
                      f"drawn (older_share {older_share:g}: weight {w_old:.3f} each)"),
        "fingerprint": train.fingerprint(), "samples": len(train),
        "holdout": {"path": str(live.path), "ranges": _ranges(live, hold_rows),
                    "samples": int(len(hold_rows)), "minutes": holdout_min,
                    "gap_s": horizon_s, "fingerprint": holdout.fingerprint()},
    }
    lineage["human_goals"] = ("older blocks their own" if own_goals is not None
                              else "the recent data's for every sample")
    return Selection(train, holdout, lineage, recent, pools, goals, seen)


def recent_goal_table(recent: Dataset, parent, sigma_m: float = 0.1):
    """The human goals of the cell as it is now: each operation's mean human position in the
    recent data, or the parent model's where the recent data do not have the operation."""
    return goals_of(recent, np.arange(len(recent)), parent.goal_table, sigma_m)


SAFETY_BIN_M = 0.1
SAFETY_MIN_SAMPLES = 20  # per distance bin, in both the older and the recent data


def _s_by_distance(parts: list[tuple[Dataset, np.ndarray]], edges: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Sum of s and count per bin of the robot-human distance (in the floor plane; samples
    with a human estimate)."""
    tot, cnt = np.zeros(len(edges) + 1), np.zeros(len(edges) + 1)
    for ds, rows in parts:
        if len(rows) == 0:
            continue
        xh = ds.x_h[rows]
        ok = ~np.isnan(xh).any(axis=1)
        d = np.linalg.norm(ds.x_r[rows][ok, :2] - xh[ok, :2], axis=1)
        k = np.digitize(d, edges)
        np.add.at(tot, k, ds.s[rows][ok])
        np.add.at(cnt, k, 1.0)
    return tot, cnt


def same_cell(older: list[tuple[Dataset, np.ndarray]], recent: Dataset, parent_goals,
              recent_goals, seen: list[str], *, safety_tol: float = 0.05,
              areas_m: float = 0.5, areas_matter: bool = True) -> dict:
    """Is the cell of the recent data the cell of the older data, as far as the data show?

    - **the safety's response**: the speed scaling s as a function of the robot-human distance
      at the same instant (binned by ``SAFETY_BIN_M``; the bins with at least
      ``SAFETY_MIN_SAMPLES`` samples in both). ``safety_shift`` is the mean over the recent
      samples of the difference of the two curves, in absolute value. Whatever the safety
      system's logic, it acts on the present state, not on what the operator does next: this
      curve stays where the operator's habits, a box or the areas changed, and moves when the
      safety's distances did (bench/adaptation.py's cells: 0.001-0.005 after those changes and
      between two halves of an unchanged shift, 0.25-0.28 after the thresholds x1.5);
    - **the operator's areas**: each operation's mean position in the recent data against the
      running model's goal table (``areas_shift_m``, the largest; 0.16-0.34 m after the habits
      changed, from walking paths twice as spread; 1.5 m after the areas moved).

    ``same``: ``safety_shift <= safety_tol`` and ``areas_shift_m <= areas_m``: then the older
    data still say what the cell does, where the recent data have not been yet. With
    ``areas_matter`` False (the older samples keep the goals of their own time, JobSpec's
    ``older_goals`` "own"), the areas are told but do not decide: an older sample then says
    what the cell did with the operator going where they went then.
    """
    edges = np.arange(SAFETY_BIN_M, 10.0, SAFETY_BIN_M)
    t_o, n_o = _s_by_distance(older, edges)
    t_r, n_r = _s_by_distance([(recent, np.arange(len(recent)))], edges)
    both = (n_o >= SAFETY_MIN_SAMPLES) & (n_r >= SAFETY_MIN_SAMPLES)
    if both.any():
        diff = np.abs(t_r[both] / n_r[both] - t_o[both] / n_o[both])
        shift = float(np.average(diff, weights=n_r[both]))
    else:
        shift = float("nan")  # nothing to compare: not the same cell as far as we know
    names = list(recent_goals.names)
    moved = [float(np.linalg.norm(np.asarray(recent_goals.mu[names.index(o)], dtype=float)
                                  - np.asarray(parent_goals.mu[names.index(o)], dtype=float)))
             for o in seen]
    areas = max(moved, default=0.0)
    same = bool(np.isfinite(shift) and shift <= safety_tol
                and (areas <= areas_m or not areas_matter))
    return {"safety_shift": round(shift, 4) if np.isfinite(shift) else None,
            "safety_bins": int(both.sum()), "safety_tol": safety_tol,
            "areas_shift_m": round(areas, 3), "areas_m": areas_m,
            "areas_matter": areas_matter, "same": same}


def describe_same_cell(check: dict) -> str:
    """What :func:`same_cell` found, for the operator (the HMI's last decision, the registry's
    reason): which part of the cell the recent data show changed."""
    shift = check.get("safety_shift")
    parts = []
    if shift is None:
        parts.append("the safety's response: not comparable (too few samples)")
    else:
        parts.append(f"the safety's response to the robot-human distance moved {shift:.3g} "
                     + ("(changed" if shift > check["safety_tol"] else "(as before")
                     + f", tolerance {check['safety_tol']:g})")
    a = check["areas_shift_m"]
    parts.append(f"the operator's areas moved up to {a:.2f} m "
                 + ("(changed" if a > check["areas_m"] else "(as before")
                 + f", tolerance {check['areas_m']:g} m"
                 + ("" if check.get("areas_matter", True)
                    else "; older data keep the areas of their time") + ")")
    return "; ".join(parts) + f": older data at {check['older_share']:g}"
