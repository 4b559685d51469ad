"""The model chosen per cell from the cell's own data: `hrc-cell train` without a hand-written
``[learning]`` choice (``features = "auto"``, the default).

A cell nobody here has seen gets no hand tuning. Instead a few candidate models (inputs,
target, horizon, layers, ensembling: :data:`CANDIDATES`) are trained on part of the cell's
recording and judged by the decisions they lead to, not by their test MSE: on the held-out
recording's place decisions, each candidate's greedy choice (the box it predicts fastest) is
scored by a **doubly robust off-policy estimate** of the place time it would have had
(Dudik, Langford, Li, "Doubly robust policy evaluation and learning", ICML 2011):

    V(pi) = mean_d [ q(d, pi(d)) + 1{pi(d) = a_d} / p_d * (r_d - q(d, a_d)) ]

over the held-out decisions d, with a_d the box the collecting policy chose, p_d its
probability (recorded with each decision: uniform over the available boxes for the random
collection, the exploration share's for a heuristic that explores), r_d the place time that
followed, and q a control variate: the place-time candidate with the lowest validation MSE (the
same q for every candidate, so the candidates' estimates differ only where their choices
differ). The estimate is unbiased whatever q is (the probabilities are known); q only lowers its
variance. The estimator, its cluster-robust standard errors and the paired comparison are
runtime/ope.py's (the same as `hrc-cell evaluate --data`). The held-out part is whole runs (the
last ``holdout_frac`` of them; of a recording of fewer than four runs, the last ``holdout_frac``
of each run's time), so no held-out decision was seen in training.

Why not the test MSE: a model can have the lowest MSE and still rank the boxes of one state
worse (its errors correlated with the box), and it is the ranking that costs time. The chosen
candidate is then retrained on the whole recording (its settings, all the data); model.json
keeps the choice: every candidate's held-out decision value, its standard error, its MSE,
and the sentence saying why the winner won. The same decisions also give the heuristics'
estimated place time (random, reactive, nearest-reactive), so the choice can say whether the
data show the learned greedy beating them.

A one-step estimate: it scores each decision as if the next ones were unchanged, so variant
2's shrinking box set (a box used now is not available later) is not in it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from runtime.dataset import Dataset, DatasetError
from runtime.learning.features import at_box, place_time_remaining

#: the heuristics the choice also estimates (runtime.recommend.HEURISTICS less
#: round-robin, whose choices depend on its own earlier ones)
HEURISTICS = ("random", "reactive", "nearest-reactive")


@dataclass(frozen=True)
class Candidate:
    """One model setting to try. ``horizon``: seconds, or "place" for the recording's median
    place duration (the paper's w ~ the duration of one action, measured instead of guessed)."""

    name: str
    features: str
    target: str
    horizon: float | str = "place"
    hidden_layers: int = 5
    ensemble: int = 1

    def horizon_s(self, place_median_s: float) -> float:
        return float(place_median_s if self.horizon == "place" else self.horizon)


#: the candidates: the paper's model (its inputs, the mean s over one measured place action);
#: the place-time target on the motion inputs (5 and 3 hidden layers) and on the operations
#: model's forecast (runtime.learning.features, "ops"). K is estimated from the data in each
#: training (clustering of the observed s). An ensemble of 3 was a candidate too: it never won
#: on the tuning cells and costs three trainings, so it is left to `--ensemble`.
CANDIDATES: tuple[Candidate, ...] = (
    Candidate("motion-place", "motion", "place_s"),
    Candidate("paper-mean", "paper", "mean_s"),
    Candidate("motion-place-L3", "motion", "place_s", hidden_layers=3),
    Candidate("ops-place", "ops", "place_s"),
)


class ChoiceError(ValueError):
    pass


#: held-out decisions needed to rank candidates by them (fewer: the validation MSE decides)
MIN_DECISIONS = 30


def split_holdout(ds: Dataset, holdout_frac: float) -> tuple[np.ndarray, dict[int, float]]:
    """The held-out part of a recording: with four runs or more, its last ``holdout_frac`` of
    the runs, whole; with fewer (a live cell's session is one long run), the last
    ``holdout_frac`` of each run's time. Returns (a mask of the training samples, run -> the
    time from which that run is held out)."""
    runs = np.unique(ds.run)
    if len(runs) >= 4:
        n_out = max(1, int(round(holdout_frac * len(runs))))
        cut = {int(r): -np.inf for r in runs[-n_out:]}
    else:
        cut = {}
        for r in runs:
            t = ds.t_s[ds.run == r]
            cut[int(r)] = float(t[0] + (1.0 - holdout_frac) * (t[-1] - t[0]))
    held_from = np.array([cut.get(int(r), np.inf) for r in ds.run])
    return ds.t_s < held_from, cut


def subset(ds: Dataset, mask: np.ndarray) -> Dataset:
    """The samples of ``mask`` (run numbers kept, so windows never bridge two runs)."""
    m = mask
    return Dataset(ds.path, dict(ds.meta), ds.run[m], ds.t_s[m], ds.x_r[m], ds.x_h[m],
                   ds.g_r[m], ds.h_op[m], ds.s[m], None if ds.g_h is None else ds.g_h[m])


def place_median_s(ds: Dataset, pick_m) -> float:
    """Median duration of the recording's place actions [s] (from their first sample)."""
    box = at_box(ds.g_r, pick_m)
    start = box & ~np.concatenate([[False], box[:-1]])
    rem = place_time_remaining(ds, pick_m)[start]
    rem = rem[~np.isnan(rem)]
    if rem.size == 0:
        raise DatasetError(ds.path, "samples", "no place action recorded to its end")
    return float(np.median(rem))


def _by_validation(candidates: Sequence[Candidate], trained: dict, w_place: float,
                   goal_sigma_m: float, why_not: str,
                   log: Callable[[str], None] | None) -> Choice:
    """The fallback of a recording that cannot rank candidates by their decisions: the
    lowest validation MSE among the place-time candidates (comparable: the same target)."""
    timed = [c for c in candidates if c.target == "place_s"] or list(candidates)
    best = min(timed, key=lambda c: float(trained[c.name].meta["val_mse"]))
    why = (f"{best.name}: the lowest validation MSE of the {best.target} candidates; the "
           f"choice could not judge decisions: {why_not}")
    if log:
        log(f"model choice: {why}")
    rows = {c.name: {**asdict(c), "horizon_s": round(c.horizon_s(w_place), 3),
                     "val_mse": round(float(trained[c.name].meta["val_mse"]), 6)}
            for c in candidates}
    report = {"method": "validation MSE (fallback: no decisions to judge)", "chosen": best.name,
              "why": why, "place_median_s": round(w_place, 3), "candidates": rows}
    return Choice(best, best.horizon_s(w_place), report, goal_sigma_m)


@dataclass
class Choice:
    chosen: Candidate
    horizon_s: float
    report: dict  # what model.json keeps under "choice"
    goal_sigma_m: float = 0.1


def _train_candidate(job: tuple) -> tuple[str, object]:
    """Worker: train one candidate on the training runs; returns (name, SlowdownModel)."""
    ds, cfg, cand, horizon_s, seed, max_epochs, goal_sigma_m = job
    from runtime.learning.train import train_model

    lc = cfg.learning
    res = train_model(ds, horizon_s=horizon_s, hidden_layers=cand.hidden_layers,
                      width=lc.hidden_width, max_epochs=max_epochs or lc.max_epochs,
                      batch_size=lc.batch_size, lr=lc.learning_rate, patience=lc.patience,
                      seed=seed, ensemble=cand.ensemble, split="blocked",
                      feature_set=cand.features, target=cand.target,
                      pick_m=cfg.robot.pick_position_m, goal_sigma_m=goal_sigma_m)
    return cand.name, res.model


def choose(ds: Dataset, cfg, candidates: Sequence[Candidate] = CANDIDATES,
           holdout_frac: float = 0.25, seed: int = 0, workers: int = 2,
           max_epochs: int | None = None, goal_sigma_m: float = 0.1,
           log: Callable[[str], None] | None = None) -> Choice:
    """Train every candidate on the training runs and judge it on the held-out runs'
    decisions (the module docstring); returns the winner, its horizon and the report."""
    import multiprocessing as mp

    pick = cfg.robot.pick_position_m
    train_mask, held_from = split_holdout(ds, holdout_frac)
    train_ds = subset(ds, train_mask)
    w_place = place_median_s(train_ds, pick)
    jobs = [(train_ds, cfg, c, c.horizon_s(w_place), seed, max_epochs, goal_sigma_m)
            for c in candidates]
    if log:
        log(f"model choice: {len(candidates)} candidates trained on {int(train_mask.sum())} "
            f"samples, judged on the decisions of the held-out {int((~train_mask).sum())}")
    if workers > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            trained = dict(pool.map(_train_candidate, jobs, chunksize=1))
    else:
        trained = dict(_train_candidate(j) for j in jobs)
    from runtime.ope import load_decisions

    try:
        dec = [d for d in load_decisions(ds.path) if d.t_s >= held_from.get(d.run, np.inf)]
        short = (f"only {len(dec)} held-out place decisions (at least {MIN_DECISIONS} are "
                 "needed to rank candidates by their decisions)") if len(dec) < MIN_DECISIONS \
            else None
    except DatasetError as e:
        short = f"no decision records ({e})"
    if short is not None:  # said in the report and the log, not hidden
        return _by_validation(candidates, trained, w_place, goal_sigma_m, short, log)
    best, report = judge(dec, candidates, trained, cfg, w_place, log)
    report["holdout"] = {str(r): (None if t == -np.inf else round(t, 1))
                         for r, t in held_from.items() if t != np.inf}
    return Choice(best, best.horizon_s(w_place), report, goal_sigma_m)


def judge(dec: list, candidates: Sequence[Candidate], trained: dict, cfg, w_place: float,
          log: Callable[[str], None] | None = None) -> tuple[Candidate, dict]:
    """The candidate whose greedy choices have the shortest estimated place time on the
    logged decisions ``dec`` (runtime.ope.LoggedDecision; ``trained``: candidate name ->
    model), and the report (module doc)."""
    from runtime.ope import compare, estimate
    from runtime.scheduling.learned import GreedyPolicy

    timed = [c for c in candidates if c.target == "place_s"]
    if not timed:
        raise ChoiceError("the model choice needs at least one candidate of the place_s "
                          "target (its control variate)")
    # one control variate for all: the place-time candidate that fits the held-out data best
    q = min((trained[c.name] for c in timed), key=lambda m: float(m.meta["val_mse"]))

    def greedy(m):
        return lambda run: GreedyPolicy(m)

    est = {c.name: estimate(dec, greedy(trained[c.name]), model=q, cfg=cfg)
           for c in candidates}
    heur = {h: estimate(dec, h, model=q, cfg=cfg) for h in HEURISTICS}
    logged = float(np.mean([d.place_s for d in dec]))
    order = sorted(candidates, key=lambda c: est[c.name].place_s)
    best = order[0]
    runner = order[1] if len(order) > 1 else None
    rows = {}
    for c in candidates:
        m, e = trained[c.name], est[c.name]
        d, se = compare(e, est[best.name]) if c is not best else (0.0, 0.0)
        rows[c.name] = {**asdict(c), "horizon_s": round(c.horizon_s(w_place), 3),
                        "place_s": round(e.place_s, 4), "se_s": round(e.se_s, 4),
                        "matched": e.matched, "diff_vs_chosen_s": round(d, 4),
                        "diff_se_s": round(se, 4),
                        "test_mse": round(float(m.meta["test_mse"]), 6),
                        "val_mse": round(float(m.meta["val_mse"]), 6)}
    bh = min(heur, key=lambda k: heur[k].place_s)
    d_h, se_h = compare(heur[bh], est[best.name])
    why = (f"{best.name} ({best.features} inputs, target {best.target}"
           + (f", w {best.horizon_s(w_place):.1f} s" if best.target == "mean_s" else "")
           + f", {best.hidden_layers} layers" + (f", {best.ensemble} networks"
                                                 if best.ensemble > 1 else "")
           + f"): its greedy choices have the shortest estimated place time on the "
           f"{len(dec)} held-out decisions, {est[best.name].place_s:.2f} s")
    if runner is not None:
        dr, ser = compare(est[runner.name], est[best.name])
        why += f", {dr:+.2f} s for the next, {runner.name} (standard error {ser:.2f} s)"
    why += (f"; the best heuristic there, {bh}, {heur[bh].place_s:.2f} s "
            f"({d_h:+.2f} s, standard error {se_h:.2f} s); the logged choices {logged:.2f} s")
    report = {"method": "doubly robust off-policy estimate of each candidate's greedy place "
                        "time on the held-out runs' decisions (runtime/learning/choice.py, "
                        "runtime/ope.py)",
              "chosen": best.name, "why": why, "decisions": len(dec),
              "place_median_s": round(w_place, 3), "logged_place_s": round(logged, 4),
              "control_variate": q.meta.get("feature_set", "paper") + "/place_s",
              "candidates": rows,
              "heuristics": {k: {"place_s": round(v.place_s, 4), "se_s": round(v.se_s, 4)}
                             for k, v in heur.items()},
              "learned_vs_best_heuristic_s": round(-d_h, 4),
              "learned_vs_best_heuristic_se_s": round(se_h, 4)}
    if log:
        log(f"model choice: {why}")
    return best, report


def train_choice(data_dir: str | Path | Dataset, cfg, ch: Choice, out_dir: str | Path,
                 seed: int = 0, progress: bool = False, max_epochs: int | None = None):
    """Train the chosen candidate on the whole data set and write it to ``out_dir`` with the
    choice in model.json; returns the TrainResult."""
    from runtime.dataset import load_dataset
    from runtime.learning.train import finish_model_dir, train_model

    ds = data_dir if isinstance(data_dir, Dataset) else load_dataset(data_dir)
    c, lc = ch.chosen, cfg.learning
    res = train_model(ds, horizon_s=ch.horizon_s, hidden_layers=c.hidden_layers,
                      width=lc.hidden_width, max_epochs=max_epochs or lc.max_epochs,
                      batch_size=lc.batch_size, lr=lc.learning_rate, patience=lc.patience,
                      seed=seed, progress=progress, ensemble=c.ensemble, split=lc.split,
                      feature_set=c.features, target=c.target,
                      pick_m=cfg.robot.pick_position_m, goal_sigma_m=ch.goal_sigma_m)
    res.model.meta["choice"] = ch.report
    finish_model_dir(res, cfg, out_dir)
    return res


def train_chosen(data_dir: str | Path | Dataset, cfg, out_dir: str | Path, seed: int = 0,
                 progress: bool = False, workers: int = 2,
                 candidates: Sequence[Candidate] = CANDIDATES,
                 max_epochs: int | None = None, goal_sigma_m: float = 0.1,
                 log: Callable[[str], None] | None = None):
    """Choose the model on the data set (:func:`choose`), then train the winner on all of it
    (:func:`train_choice`); returns the TrainResult."""
    from runtime.dataset import load_dataset

    ds = data_dir if isinstance(data_dir, Dataset) else load_dataset(data_dir)
    ch = choose(ds, cfg, candidates, seed=seed, workers=workers, max_epochs=max_epochs,
                goal_sigma_m=goal_sigma_m, log=log)
    return train_choice(ds, cfg, ch, out_dir, seed=seed, progress=progress,
                        max_epochs=max_epochs)


def is_auto(cfg, feature_set: str | None = None, target: str | None = None) -> bool:
    """Whether a training with these options (None: the cell's ``[learning]`` table) chooses
    its model from the data."""
    from runtime.config import AUTO

    return (feature_set or cfg.learning.features) == AUTO or \
        (target or cfg.learning.target) == AUTO


def candidates_for(cfg, feature_set: str | None = None,
                   target: str | None = None) -> tuple[Candidate, ...]:
    """The candidates that fit what is fixed (a feature set or a target that is not auto)."""
    from runtime.config import AUTO

    f = feature_set or cfg.learning.features
    t = target or cfg.learning.target
    out = tuple(c for c in CANDIDATES if f in (AUTO, c.features) and t in (AUTO, c.target))
    if not out or not any(c.target == "place_s" for c in out):
        # a fixed choice outside the list: the candidates' shapes with that feature set/target
        base = [Candidate(f"{c.name}", f if f != AUTO else c.features,
                          t if t != AUTO else c.target, c.horizon, c.hidden_layers, c.ensemble)
                for c in CANDIDATES]
        out = tuple({(c.features, c.target, c.hidden_layers, c.ensemble): c
                     for c in base}.values())
        if not any(c.target == "place_s" for c in out):
            out += (Candidate("motion-place", "motion", "place_s"),)
    return out


def train_for_cell(data_dir: str | Path | Dataset, cfg, out_dir: str | Path, *,
                   feature_set: str | None = None, target: str | None = None,
                   log: Callable[[str], None] | None = None, workers: int = 2,
                   max_epochs: int | None = None, **options):
    """`hrc-cell train` and every pipeline that trains a cell's model: the model chosen from
    the data (:func:`train_chosen`) when the inputs or the target are "auto" (a cell without a
    hand-written ``[learning]`` choice), else :func:`runtime.learning.train.train_from_dataset`
    with the options as given."""
    from runtime.learning.train import train_from_dataset

    if not is_auto(cfg, feature_set, target):
        return train_from_dataset(data_dir, cfg, out_dir, feature_set=feature_set,
                                  target=target, **options)
    seed = options.pop("seed", 0)
    progress = options.pop("progress", False)
    options.pop("horizon_s", None)  # the choice measures it (candidates' "place" horizon)
    goal_sigma_m = options.pop("goal_sigma_m", 0.1)
    if any(v is not None for v in options.values()):
        given = ", ".join(k for k, v in options.items() if v is not None)
        raise ChoiceError(f"{given}: not with an automatic model choice; give --features and "
                          "--target too (or set them in the cell's [learning] table)")
    return train_chosen(data_dir, cfg, out_dir, seed=seed, progress=progress, workers=workers,
                        candidates=candidates_for(cfg, feature_set, target),
                        max_epochs=max_epochs, goal_sigma_m=goal_sigma_m, log=log)
