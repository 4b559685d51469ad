"""How a retraining's candidate is validated against the running model on held-out recent
data (runtime/learning/retrain.py runs it).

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

from typing import TYPE_CHECKING

import numpy as np

from runtime.dataset import Dataset
from runtime.learning.features import at_box, build_features
from runtime.learning.selection import RetrainError

if TYPE_CHECKING:
    from runtime.learning.jobspec import JobSpec
    from runtime.learning.selection import Selection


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


def validate(cand, pp: np.ndarray, y: np.ndarray, blocks: np.ndarray, sel: Selection,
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


def preferred(a: dict, b: dict) -> bool:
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
                       pick_m, getattr(model, "operations", None))
    keep = np.ones(len(w.y), dtype=bool)
    if pick_m is not None:
        keep = at_box(ds.g_r[w.index], pick_m)
        if not keep.any():
            raise RetrainError(f"{ds.path}: no place motion in the held-out data")
    idx = np.asarray(w.index)[keep]
    g = ds.g_r[idx]
    new = np.ones(len(idx), dtype=bool)
    new[1:] = (np.diff(idx) != 1) | (np.abs(np.diff(g, axis=0)).sum(axis=1) > 1e-9)
    return (np.asarray(model.predict(w.X[keep]), dtype=float),
            np.asarray(w.y[keep], dtype=float), np.cumsum(new))
