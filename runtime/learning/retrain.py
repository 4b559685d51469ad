"""Retraining in the background: one job = one separate process that trains a candidate model
on the cell's recent data and validates it against the running model.

    python -m runtime.learning.retrain JOB_DIR        (started by runtime/learning/learner.py
                                                       or `hrc-cell models retrain`)

``JOB_DIR/job.json`` says what to train (:class:`JobSpec`). The process, never the cell's
controller, does all the work: it reads the datasets (a snapshot of what is on disk; the
recorder goes on appending, and a cut last row is dropped as the reader always does), selects
the data, trains through the same pipeline as `hrc-cell train` (:func:`train_from_dataset`
with the scenario's learning settings, and the running model's inputs, target and horizon),
scores the candidate and the running model on the
held-out data, and writes the candidate, whole, into ``REGISTRY/.incoming/ID`` before renaming
it into ``REGISTRY/models/ID`` (one rename: a model is there entirely or not at all). It
reports its progress in ``JOB_DIR/progress.json`` (stage, epoch) and its result in
``JOB_DIR/result.json``; it never writes a dataset, the registry's log or the running model,
so a process that crashes or is killed leaves all three as they were. The process runs at a
lower CPU priority (nice 10) with one torch thread.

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

Two candidates (``parent_network``, on by default): the network trained here, and the running
model's network as it is with the recent goal table (no training: when the operator's areas
moved, the network's inputs still say where the operator goes, only the table is wrong). Both
are validated as below on the same held-out data; the one that is better where the other is
not, or with a ranking error no higher, is the candidate (its lineage's ``network`` says
which, and the other's figures are kept beside its own). The trained one is fine-tuned from
the running network by default (``train_init`` "parent": its K, layers and input
normalization, the network it starts from the early stopping's first candidate), or trained
from random weights ("scratch"). bench/adaptation.py, seeds 1 / 2 (README, "Measured here"):
after the areas moved the first candidate was the running network with the new goals (0.08 /
0.33x the running model's MSE; the trained one 0.58 / 0.59x ranking error), penalty 6.4 /
9.9 % against 10.5 / 8.9 % with trained candidates only; after the thresholds change
fine-tuned candidates 10.4 / 11.6 % against 15.3 / 14.3 % from scratch (frozen 10.4 / 12.3).

Verdict: the candidate is **better** when, on the held-out place motions, both

- its MSE is at most ``(1 - margin)`` x the running model's (default margin 0.1: 10 % lower),
- and its *ranking error* is at most ``(1 - margin)`` x the running model's: the MSE left after
  the best increasing affine map ``a + b * prediction`` (b > 0) of each model's predictions,
  fitted on the held-out data for each model alone (``(1 - r^2) var(y)``; all of ``var(y)``
  when b <= 0). Greedy takes the box of the best prediction, a choice no increasing affine map
  changes: a model whose error is an overall offset or scale still ranks the boxes as well.
  Measured on the busy paper-real (bench/adaptation.py, safety thresholds x1.5): candidates
  trained on 10-30 min of the changed cell had 0.70-0.81x the running model's MSE but
  1.32-1.46x its ranking error, and greedy with them ran slower than with the running model;
  after the operator's areas moved, the candidates' ranking errors were 0.24-0.88x;
- and its improvement stands out from the noise of a few minutes of held-out data: the mean
  over the held-out place motions of each motion's mean (parent's squared error - the
  candidate's) is at least ``min_z`` (1.0) standard errors above 0 (a motion's samples are not
  independent, motions nearly are; 5 min hold ~18). On the busy paper-real without change, a
  candidate trained on the 7 minutes after a false alarm had 0.81x the MSE and 0.85x the
  ranking error of the running model on 9 held-out places, at z = 0.3: swapped in, it started
  a chain of five swaps of ever more local models. bench/adaptation.py, seeds 1 and 2, min_z
  0 / 1.0 / 1.5: swaps without change 0+5 / 0+0 / 0+0; penalty after the areas moved (frozen
  24.8 / 27.6 %) 8.2+12.6 / 9.7+11.6 / 10.7+17.1 %: 1.0 stops the chain and keeps most of the
  adaptation;

else **worse**. The cell swaps a better one
in at its next task boundary and keeps a worse one in the registry as rejected, with the
figures (runtime/learning/learner.py).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from runtime.dataset import Dataset, load_dataset
from runtime.learning.features import build_features, segments
from runtime.learning.registry import Registry, RegistryError, now_iso

JOB = "job.json"
PROGRESS = "progress.json"
RESULT = "result.json"
LOGFILE = "retrain.log"
REASONS = ("drift", "schedule", "operator")
OLDER_GOALS = ("own", "recent")
TRAIN_INIT = ("parent", "scratch")


class RetrainError(ValueError):
    """A retraining that cannot be done as asked (not enough data, data of another cell)."""


@dataclass
class JobSpec:
    id: str  # the candidate's model id in the registry
    registry: str
    scenario: str  # a packaged scenario's name or a TOML path
    parent: str  # the running model's id
    reason: str  # drift, schedule or operator
    live: str  # the live dataset directory
    older: list[str] = field(default_factory=list)
    recent_min: float = 30.0
    holdout_min: float = 3.0
    older_share: float = 0.5
    block_min: float = 5.0
    margin: float = 0.1
    min_z: float = 1.0
    min_recent_min: float = 2.0
    # after a drift alarm: the older share when the cell is the same cell (same_cell below),
    # None: always ``older_share``
    older_share_same_cell: float | None = None
    same_safety_tol: float = 0.05
    same_areas_m: float = 0.5
    # the human goals of the older samples: "own", each older block's own (each operation's
    # mean position in that block), or "recent", the recent data's for every sample
    older_goals: str = "recent"
    # also score the running model's network with the recent goal table (no training: what
    # the operator's areas moving asks for) and take it as the candidate when it validates
    # better than the trained one
    parent_network: bool = False
    # the trained candidate starts from "scratch" (random weights) or from the "parent"'s
    # network (fine-tuned on the selected data; a parent of several networks: from scratch)
    train_init: str = "scratch"
    seed: int = 0
    trigger_t_s: float | None = None  # cell time of the trigger (documentation)
    by: str = "cell"

    def write(self, job_dir: Path) -> Path:
        job_dir.mkdir(parents=True, exist_ok=True)
        p = job_dir / JOB
        _write_json(p, asdict(self))
        return p

    @classmethod
    def read(cls, job_dir: Path) -> JobSpec:
        p = Path(job_dir) / JOB
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RetrainError(f"{p}: (file): unreadable job: {e}") from None
        try:
            spec = cls(**d)
        except TypeError as e:
            raise RetrainError(f"{p}: {e}") from None
        if spec.train_init not in TRAIN_INIT:
            raise RetrainError(f"{p}: train_init: expected one of {', '.join(TRAIN_INIT)}, "
                               f"got {spec.train_init!r}")
        if spec.older_goals not in OLDER_GOALS:
            raise RetrainError(f"{p}: older_goals: expected one of {', '.join(OLDER_GOALS)}, "
                               f"got {spec.older_goals!r}")
        if spec.reason not in REASONS:
            raise RetrainError(f"{p}: reason: expected one of {', '.join(REASONS)}, got "
                               f"{spec.reason!r}")
        return spec


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    tmp.replace(path)


# --------------------------------------------------------------------------- data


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


def ranking_mse(pred: np.ndarray, y: np.ndarray) -> float:
    """The MSE left after the best increasing affine map of ``pred`` onto ``y`` (least squares;
    ``var(y)`` when the best slope is not positive): the part of a model's error that can
    change which box is best (see the module)."""
    pred, y = np.asarray(pred, dtype=float), np.asarray(y, dtype=float)
    var_p = float(np.var(pred))
    if var_p <= 0.0:
        return float(np.var(y))
    slope = float(np.mean((pred - pred.mean()) * (y - y.mean()))) / var_p
    if slope <= 0.0:
        return float(np.var(y))
    fit = y.mean() + slope * (pred - pred.mean())
    return float(np.mean((fit - y) ** 2))


def improvement_z(parent_err_sq: np.ndarray, cand_err_sq: np.ndarray, blocks: np.ndarray
                  ) -> tuple[float, int]:
    """How clearly the candidate's squared errors are below the parent's: the mean over place
    motions (``blocks``: one id per sample) of each motion's mean difference, in standard
    errors of that mean (the samples of one motion are not independent, the motions nearly
    are); and the number of motions. 1e6 when every motion improved by the same amount; 0
    with fewer than 2 motions."""
    d = np.asarray(parent_err_sq, dtype=float) - np.asarray(cand_err_sq, dtype=float)
    ids, inv = np.unique(np.asarray(blocks), return_inverse=True)
    k = len(ids)
    if k < 2:
        return 0.0, k
    per = np.bincount(inv, weights=d, minlength=k) / np.bincount(inv, minlength=k)
    se = float(np.std(per, ddof=1)) / np.sqrt(k)
    m = float(per.mean())
    if se <= 0.0:
        return (1e6 if m > 0 else 0.0), k
    return m / se, k


def _validate(cand, pp: np.ndarray, y: np.ndarray, blocks: np.ndarray, sel: Selection,
              spec: JobSpec, pick_m) -> dict:
    """The candidate against the running model on the held-out place motions (``pp``, ``y``,
    ``blocks``: the running model's predictions there, the targets, the motions), with the
    verdict (module doc)."""
    pc, y_c, _ = holdout_predictions(cand, sel.holdout, pick_m)
    if len(y_c) != len(y) or not np.allclose(y_c, y):
        raise RetrainError(f"{spec.parent}: scored on other held-out samples than the candidate")
    cand_mse, parent_mse = float(np.mean((pc - y) ** 2)), float(np.mean((pp - y) ** 2))
    cand_rank, parent_rank = ranking_mse(pc, y), ranking_mse(pp, y)
    z, places = improvement_z((pp - y) ** 2, (pc - y) ** 2, blocks)
    ratio = cand_mse / parent_mse if parent_mse > 0 else float("inf")
    rank_ratio = cand_rank / parent_rank if parent_rank > 0 else float("inf")
    keep = 1.0 - spec.margin
    better = ratio <= keep and rank_ratio <= keep and z >= spec.min_z
    return {**sel.lineage["holdout"], "scored": len(y),
            "scored_what": "place motions (g_r at a box)",
            "candidate_mse": round(cand_mse, 6), "parent_mse": round(parent_mse, 6),
            "ratio": round(ratio, 4),
            "candidate_ranking_mse": round(cand_rank, 6),
            "parent_ranking_mse": round(parent_rank, 6),
            "ranking_ratio": round(rank_ratio, 4), "margin": spec.margin,
            "places": places, "improvement_z": round(z, 3),
            "min_z": spec.min_z,
            "rule": f"better when candidate_mse <= {keep:g} x parent_mse, "
                    f"candidate_ranking_mse <= {keep:g} x parent_ranking_mse and "
                    f"improvement_z >= {spec.min_z:g}",
            "verdict": "better" if better else "worse"}


def _preferred(a: dict, b: dict) -> bool:
    """Is validation ``a`` (the running network with the recent goals) the one to keep over
    ``b`` (the trained one): better where ``b`` is not, or both better (or both not) and a
    ranking error no higher (a tie: the fine-tuning kept the network it started from)."""
    if (a["verdict"] == "better") != (b["verdict"] == "better"):
        return a["verdict"] == "better"
    return a["candidate_ranking_mse"] <= b["candidate_ranking_mse"]


def holdout_predictions(model, ds: Dataset, pick_m=None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's predictions and targets on ``ds`` (its own goal table, horizon, inputs and
    target) and, for each sample, the number of its place motion (a run of consecutive rows
    with the same g_r). With ``pick_m`` (the pick point), only the samples of place motions (g_r
    at a box) are scored: the states a scheduling decision is about (during a pick g_r is the
    pick point, whatever the policy does)."""
    w = build_features(ds, model.goal_table, model.horizon_s,
                       getattr(model, "feature_set", "paper"), getattr(model, "target", "mean_s"),
                       pick_m)
    keep = np.ones(len(w.y), dtype=bool)
    if pick_m is not None:
        keep = np.linalg.norm(ds.g_r[w.index] - np.asarray(pick_m, dtype=float), axis=1) > 1e-3
        if not keep.any():
            raise RetrainError(f"{ds.path}: no place motion in the held-out data")
    idx = np.asarray(w.index)[keep]
    g = ds.g_r[idx]
    new = np.ones(len(idx), dtype=bool)
    new[1:] = (np.diff(idx) != 1) | (np.abs(np.diff(g, axis=0)).sum(axis=1) > 1e-9)
    return (np.asarray(model.predict(w.X[keep]), dtype=float),
            np.asarray(w.y[keep], dtype=float), np.cumsum(new))


# --------------------------------------------------------------------------- the process


class _FileProgress:
    """A progress bar (tqdm's interface) that writes ``progress.json`` at most twice a
    second."""

    def __init__(self, path: Path, total: int, desc: str, unit: str, stage: str) -> None:
        self.path, self.total, self.desc, self.unit, self.stage = path, total, desc, unit, stage
        self.n = 0
        self.postfix: dict = {}
        self._last = 0.0
        self._write(force=True)

    def _write(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < 0.5:
            return
        self._last = now
        _write_json(self.path, {"stage": self.stage, "desc": self.desc, "unit": self.unit,
                                "done": self.n, "total": self.total,
                                "fraction": round(self.n / self.total, 4) if self.total else 0.0,
                                **self.postfix, "updated": now_iso()})

    def update(self, k: int = 1) -> None:
        self.n += k
        self._write()

    def set_postfix(self, **kw) -> None:
        self.postfix = {k: str(v) for k, v in kw.items()}

    def close(self) -> None:
        self._write(force=True)


def _stage(job_dir: Path, stage: str, **extra) -> None:
    _write_json(job_dir / PROGRESS, {"stage": stage, "done": 0, "total": 0, "fraction": 0.0,
                                     **extra, "updated": now_iso()})


def run_job(job_dir: str | Path) -> dict:
    """Do the job of ``job_dir`` (in this process: the child's main); returns the result."""
    from runtime.config import load_scenario
    from runtime.learning.model import SlowdownModel
    from runtime.learning.train import train_from_dataset
    from runtime.progress import set_progress_factory

    t0 = time.perf_counter()
    job_dir = Path(job_dir)
    spec = JobSpec.read(job_dir)
    _stage(job_dir, "loading")
    reg = Registry(spec.registry)
    cfg = load_scenario(spec.scenario)
    reg.check_cell({"cell": cfg.name, "ops": [a.button for a in cfg.human.areas],
                    "actions": [b.name for b in cfg.robot.boxes]}, f"scenario {spec.scenario}")
    parent_dir = reg.model_dir(spec.parent)
    parent = SlowdownModel.load(parent_dir, cfg)
    live = load_dataset(spec.live)
    older = [load_dataset(p) for p in spec.older]
    for ds in (live, *older):  # data of another cell is refused
        reg.check_cell(ds.meta, str(Path(ds.path) / "meta.json"))
    own = spec.older_goals == "own"

    def select(share: float) -> Selection:
        return select_data(live, older, recent_min=spec.recent_min,
                           holdout_min=spec.holdout_min, older_share=share,
                           block_min=spec.block_min, horizon_s=parent.horizon_s,
                           seed=spec.seed, min_recent_min=spec.min_recent_min,
                           own_goals=parent.goal_table if own else None)

    sel = select(spec.older_share)
    goals, seen = (sel.goals, sel.seen) if own else recent_goal_table(sel.recent, parent)
    check = None
    if spec.older_share_same_cell is not None:
        check = same_cell(sel.older_pool, sel.recent, parent.goal_table, goals, seen,
                          safety_tol=spec.same_safety_tol, areas_m=spec.same_areas_m,
                          areas_matter=not own)
        check["older_share"] = spec.older_share_same_cell if check["same"] else spec.older_share
        if check["same"] and spec.older_share_same_cell != spec.older_share:
            sel = select(spec.older_share_same_cell)
        sel.lineage["same_cell"] = check
    _stage(job_dir, "training", samples=len(sel.train))
    set_progress_factory(lambda total, desc, unit: _FileProgress(
        job_dir / PROGRESS, total, desc, unit, "training"))
    inc = reg.incoming_dir(spec.id)
    t_train = time.perf_counter()
    # trained as the running model was (its inputs, target and horizon; the scenario's other
    # learning settings), so that the two are scored in the same units on the same samples
    init = "scratch"
    if spec.train_init == "parent" and int(parent.meta.get("ensemble", 1)) == 1:
        init = "parent"
    res = train_from_dataset(sel.train, cfg, inc, horizon_s=parent.horizon_s, seed=spec.seed,
                             progress=True, goal_table=goals,
                             feature_set=getattr(parent, "feature_set", "paper"),
                             target=getattr(parent, "target", "mean_s"),
                             init_from=parent if init == "parent" else None)
    train_wall_s = time.perf_counter() - t_train
    set_progress_factory(None)
    _stage(job_dir, "validating")
    pick = cfg.robot.pick_position_m
    pp, y, blocks = holdout_predictions(parent, sel.holdout, pick)
    validation = _validate(res.model, pp, y, blocks, sel, spec, pick)
    network = "trained"
    if spec.parent_network:
        # the running network with the recent goals: the same inputs but g_h, no training
        regoaled = dataclasses.replace(parent, goal_table=goals)
        other = _validate(regoaled, pp, y, blocks, sel, spec, pick)
        validation["parent_network"] = {k: other[k] for k in (
            "candidate_mse", "ratio", "candidate_ranking_mse", "ranking_ratio",
            "improvement_z", "verdict")}
        if _preferred(other, validation):
            other["trained_network"] = {k: validation[k] for k in (
                "candidate_mse", "ratio", "candidate_ranking_mse", "ranking_ratio",
                "improvement_z", "verdict")}
            validation, network = other, "the running model's, with the recent goal table"
    if network != "trained":  # the candidate is the parent's network: its weights, as they are
        from runtime.learning.model import WEIGHTS
        for f in (WEIGHTS, "heatmap.png"):
            (inc / f).unlink(missing_ok=True)
        shutil.copyfile(parent_dir / WEIGHTS, inc / WEIGHTS)
        meta = {k: v for k, v in parent.meta.items() if k != "lineage"}
    else:
        meta = dict(res.model.meta)
    meta["goal_table"] = goals.to_json()
    meta["lineage"] = {
        "id": spec.id, "parent": spec.parent, "reason": spec.reason, "by": spec.by,
        "created": now_iso(), "trigger_t_s": spec.trigger_t_s,
        "data": {k: v for k, v in sel.lineage.items() if k != "holdout"},
        "goal_table": {"from": "the recent data", "ops_seen": seen,
                       "ops_from_parent": [o for o in goals.names if o not in seen]},
        "validation": validation, "train_wall_s": round(train_wall_s, 2),
        "network": network, "trained_from": init,
    }
    _write_json(inc / "model.json", meta)
    dst = reg.root / "models" / spec.id
    inc.replace(dst)  # the commit point: the candidate is there whole, or not at all
    result = {"ok": True, "id": spec.id, "verdict": validation["verdict"],
              "validation": validation, "train_wall_s": round(train_wall_s, 2),
              "wall_s": round(time.perf_counter() - t0, 2), "test_mse": res.test_mse,
              "samples": len(sel.train), "network": network}
    _write_json(job_dir / RESULT, result)
    _stage(job_dir, "done", verdict=validation["verdict"])
    return result


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m runtime.learning.retrain JOB_DIR", file=sys.stderr)
        return 2
    try:
        os.nice(10)  # the cell's controller comes first
    except OSError:
        pass
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    try:
        run_job(argv[0])
    except (RetrainError, RegistryError, ValueError, OSError) as e:
        print(str(e), file=sys.stderr)
        return 2
    except Exception:
        traceback.print_exc()
        return 1
    return 0


# --------------------------------------------------------------------------- the parent side


class RetrainProcess:
    """A running job, seen from the process that started it: never waits on it."""

    def __init__(self, job_dir: Path) -> None:
        self.job_dir = Path(job_dir)
        self.started_wall = time.monotonic()
        self._log = open(self.job_dir / LOGFILE, "ab")  # noqa: SIM115 (closed in finished)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "runtime.learning.retrain", str(self.job_dir)],
            stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)
        self.returncode: int | None = None
        self.wall_s: float | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        """The exit status once the process has ended, else None (non-blocking)."""
        if self.returncode is None:
            rc = self.proc.poll()
            if rc is not None:
                self.returncode = rc
                self.wall_s = time.monotonic() - self.started_wall
                self._log.close()
        return self.returncode

    def progress(self) -> dict:
        try:
            return json.loads((self.job_dir / PROGRESS).read_text())
        except (OSError, json.JSONDecodeError):
            return {"stage": "starting"}

    def result(self) -> dict | None:
        try:
            return json.loads((self.job_dir / RESULT).read_text())
        except (OSError, json.JSONDecodeError):
            return None

    def log_tail(self, n: int = 400) -> str:
        try:
            text = (self.job_dir / LOGFILE).read_text(errors="replace")
        except OSError:
            return ""
        lines = [v for v in text.replace("\r", "\n").splitlines() if v.strip()]
        return "\n".join(lines[-5:])[-n:]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self.poll()

    def wait(self, timeout_s: float | None = None) -> int:
        self.proc.wait(timeout=timeout_s)
        return int(self.poll())


def describe_exit(rc: int) -> str:
    if rc < 0:
        import signal

        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return {1: "crashed", 2: "refused"}.get(rc, f"exit status {rc}")


if __name__ == "__main__":
    sys.exit(main())
