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
probability (uniform over the available boxes for the random collection), r_d the place time
that followed, and q a control variate: the mean prediction of the candidates of the place-time
target (it needs no further fitting, and it is the same q for every candidate, so the
candidates' estimates differ only where their choices differ). The estimate is unbiased
whatever q is (the probabilities are known); q only lowers its variance. The held-out part is
whole runs (the last ``holdout_frac`` of them), so the decisions of a held-out run were never
seen in training, and the standard errors are clustered by run (one run's decisions share an
operator's afternoon).

Why not the test MSE: a model can have the lowest MSE and still rank the boxes of one state
worse (its errors correlated with the box), and it is the ranking that costs time. The chosen
candidate is then retrained on the whole recording (its settings, all the data); model.json
keeps the choice: every candidate's held-out decision value, its standard error, its MSE,
and the sentence saying why the winner won. The same decisions also give the heuristics'
estimated place time (reactive, nearest-reactive), so the choice can say whether the data
show the learned greedy beating them.

A one-step estimate: it scores each decision as if the next ones were unchanged, so variant
2's shrinking box set (a box used now is not available later) is not in it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from runtime.dataset import Dataset, DatasetError
from runtime.learning.features import (
    at_box,
    build_features,
    place_time_remaining,
)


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


#: the candidates, in order of preference on a tie (simplest first after the paper's)
CANDIDATES: tuple[Candidate, ...] = (
    Candidate("motion-place", "motion", "place_s"),
    Candidate("paper-mean", "paper", "mean_s"),
    Candidate("motion-place-L3", "motion", "place_s", hidden_layers=3),
    Candidate("motion-place-x3", "motion", "place_s", ensemble=3),
)


class ChoiceError(ValueError):
    pass


# --------------------------------------------------------------------------- decisions


@dataclass
class Decisions:
    """The place decisions of a recording: the sample at which each place action starts."""

    row: np.ndarray  # (m,) dataset row of the first sample of the place action
    action: np.ndarray  # (m,) the box chosen
    place_s: np.ndarray  # (m,) the place time that followed [s]
    n_available: np.ndarray  # (m,) boxes available to the collecting policy
    propensity: np.ndarray  # (m,) probability the collecting policy gave the chosen box
    run: np.ndarray  # (m,) run of each decision (for clustered standard errors)


def decisions_from_samples(ds: Dataset, pick_m, action_goals: np.ndarray) -> Decisions:
    """The place decisions of a random-policy recording of variant 1 (every box available,
    each chosen with probability 1/n): the first sample of every place action the recording
    sees to its end. Datasets that record their decisions (events.jsonl, the ``decision``
    kind) give the propensities themselves: :func:`decisions_of`."""
    goals = np.asarray(action_goals, dtype=float)
    box = at_box(ds.g_r, pick_m)
    start = box & ~np.concatenate([[False], box[:-1]])
    start[1:] &= ds.run[1:] == ds.run[:-1]  # a run starting mid-place is not a decision
    start[0] = False
    rem = place_time_remaining(ds, pick_m)
    rows = np.flatnonzero(start & ~np.isnan(rem))
    if rows.size == 0:
        raise DatasetError(ds.path, "samples", "no place action recorded to its end")
    d = np.linalg.norm(ds.g_r[rows][:, None, :] - goals[None, :, :], axis=2)
    act = d.argmin(axis=1)
    if (d[np.arange(len(rows)), act] > 1e-3).any():
        bad = rows[np.flatnonzero(d[np.arange(len(rows)), act] > 1e-3)[0]]
        raise DatasetError(ds.path, f"samples row {bad + 2}, g_r",
                           "a place goal that is none of the cell's boxes (another cell?)")
    n = np.full(len(rows), len(goals))
    return Decisions(rows, act, rem[rows], n, 1.0 / n, ds.run[rows])


def decisions_of(ds: Dataset, pick_m, action_goals: np.ndarray) -> Decisions:
    """The recording's place decisions with their probabilities: from its ``decision``
    events where it has them (a collection with a heuristic and an exploration share),
    else as a random collection of variant 1 (:func:`decisions_from_samples`)."""
    dec = decisions_from_samples(ds, pick_m, action_goals)
    try:
        from runtime.dataset import read_events
        events = [e for e in read_events(ds.path) if e.get("kind") == "decision"
                  and "probabilities" in e and "available" in e]
    except (OSError, DatasetError):
        events = []
    if not events:
        return dec
    # match each place start to the decision event of its run just before it
    by_run: dict[int, list[dict]] = {}
    for e in events:
        by_run.setdefault(int(e.get("run", 0)), []).append(e)
    keep = np.ones(len(dec.row), dtype=bool)
    for i, r in enumerate(dec.row):
        evs = by_run.get(int(ds.run[r]))
        t = ds.t_s[r]
        prior = [e for e in (evs or []) if float(e["t_s"]) <= t + 1e-6]
        if not prior:
            keep[i] = False
            continue
        e = max(prior, key=lambda e: float(e["t_s"]))
        avail = [int(a) for a in e["available"]]
        probs = [float(p) for p in e["probabilities"]]
        chosen = int(e.get("chosen", e.get("box", -1)))
        if chosen != dec.action[i] or chosen not in avail:
            keep[i] = False
            continue
        dec.propensity[i] = probs[avail.index(chosen)]
        dec.n_available[i] = len(avail)
    return Decisions(*(getattr(dec, f)[keep] for f in
                       ("row", "action", "place_s", "n_available", "propensity", "run")))


# --------------------------------------------------------------------------- estimates


def box_inputs(model, ds: Dataset, rows: np.ndarray, action_goals: np.ndarray,
               pick_m) -> np.ndarray:
    """(m, A, F) the inputs ``model`` sees at each decision row for every box: the row's
    features as a recording defines them (its feature set), with g_r set to each box."""
    w = build_features(ds, model.goal_table, model.horizon_s, model.feature_set, "place_s",
                       pick_m, getattr(model, "operations", None))
    pos = np.searchsorted(w.index, rows)
    ok = (pos < len(w.index)) & (w.index[np.minimum(pos, len(w.index) - 1)] == rows)
    if not ok.all():
        raise ChoiceError(f"{ds.path}: {int((~ok).sum())} decision rows without the model's "
                          "inputs (no fresh human estimate there)")
    X = w.X[pos]
    goals = np.asarray(action_goals, dtype=np.float32)
    out = np.repeat(X[:, None, :], len(goals), axis=1)
    out[:, :, 6:9] = goals[None, :, :]
    return out


def predicted_place(model, Xb: np.ndarray) -> np.ndarray:
    """(m, A) the model's prediction for every box (seconds for place_s, the mean s else)."""
    m, A, F = Xb.shape
    return model.predict(Xb.reshape(-1, F)).reshape(m, A)


def greedy_choice(model, pred: np.ndarray) -> np.ndarray:
    """The box greedy takes: the highest score (minus seconds, or the mean s)."""
    return np.argmax(model.score(pred), axis=1)


@dataclass
class Estimate:
    value_s: float  # estimated mean place time per decision [s]
    se_s: float  # standard error, clustered by run
    match_frac: float  # share of decisions where the policy's box is the logged one
    psi: np.ndarray = field(repr=False, default=None)  # per-decision terms

    def to_json(self) -> dict:
        return {"place_s": round(self.value_s, 4), "se_s": round(self.se_s, 4),
                "match_frac": round(self.match_frac, 4)}


def clustered_se(psi: np.ndarray, run: np.ndarray) -> float:
    """Standard error of mean(psi), clustered by run (the decisions of one run are not
    independent): sqrt(sum over runs of (sum of the run's deviations)^2) / n."""
    n = len(psi)
    if n < 2:
        return math.inf
    dev = psi - psi.mean()
    _, inv = np.unique(run, return_inverse=True)
    sums = np.bincount(inv, weights=dev)
    g = len(sums)
    if g < 2:
        return float(psi.std(ddof=1) / math.sqrt(n))
    return float(math.sqrt(g / (g - 1) * float((sums ** 2).sum())) / n)


def doubly_robust(choice: np.ndarray, dec: Decisions, q: np.ndarray) -> Estimate:
    """The doubly robust estimate of the place time of the policy that picks ``choice`` (m,)
    at the decisions ``dec``, with the control variate ``q`` (m, A) in seconds."""
    m = len(choice)
    idx = np.arange(m)
    match = choice == dec.action
    psi = q[idx, choice] + match / dec.propensity * (dec.place_s - q[idx, dec.action])
    return Estimate(float(psi.mean()), clustered_se(psi, dec.run), float(match.mean()), psi)


def paired_se(a: Estimate, b: Estimate, run: np.ndarray) -> float:
    """Standard error of a.value - b.value (same decisions), clustered by run."""
    return clustered_se(a.psi - b.psi, run)


def heuristic_choices(ds: Dataset, dec: Decisions, action_goals: np.ndarray,
                      pick_m) -> dict[str, np.ndarray]:
    """The boxes the layout heuristics take at the decisions (x_h as recorded there)."""
    goals = np.asarray(action_goals, dtype=float)
    xh = ds.x_h[dec.row]
    dist = np.linalg.norm(goals[None, :, :] - xh[:, None, :], axis=2)
    d0 = np.linalg.norm(goals - np.asarray(pick_m, dtype=float), axis=1)
    near = d0 <= d0.min() + 0.05
    return {"reactive": dist.argmax(axis=1),
            "nearest-reactive": np.where(near[None, :], dist, -np.inf).argmax(axis=1)}


# --------------------------------------------------------------------------- the choice


def split_runs(ds: Dataset, holdout_frac: float) -> tuple[np.ndarray, np.ndarray]:
    """(training runs, held-out runs): the last ``holdout_frac`` of the runs held out."""
    runs = np.unique(ds.run)
    if len(runs) < 2:
        raise ChoiceError(f"{ds.path}: one run only; the model choice holds out whole runs "
                          "(collect more than one run's worth of data)")
    n_out = min(len(runs) - 1, max(1, int(round(holdout_frac * len(runs)))))
    return runs[:-n_out], runs[-n_out:]


def runs_subset(ds: Dataset, runs: np.ndarray) -> Dataset:
    """The samples of ``runs`` (run numbers kept, so windows never bridge two runs)."""
    m = np.isin(ds.run, runs)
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
    goals = cfg.action_goals()
    train_runs, test_runs = split_runs(ds, holdout_frac)
    train_ds, test_ds = runs_subset(ds, train_runs), runs_subset(ds, test_runs)
    w_place = place_median_s(train_ds, pick)
    jobs = [(train_ds, cfg, c, c.horizon_s(w_place), seed, max_epochs, goal_sigma_m)
            for c in candidates]
    if log:
        log(f"model choice: {len(candidates)} candidates on {len(train_runs)} runs, judged on "
            f"the decisions of {len(test_runs)} held-out runs")
    if workers > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            trained = dict(pool.map(_train_candidate, jobs, chunksize=1))
    else:
        trained = dict(_train_candidate(j) for j in jobs)
    dec = decisions_of(test_ds, pick, goals)
    # the held-out decisions every candidate has inputs for (a fresh human estimate)
    ok = ~np.isnan(test_ds.x_h[dec.row]).any(axis=1) & (test_ds.h_op[dec.row] >= 0)
    dec = Decisions(*(getattr(dec, f)[ok] for f in
                      ("row", "action", "place_s", "n_available", "propensity", "run")))
    if len(dec.row) < 20:
        raise ChoiceError(f"{ds.path}: only {len(dec.row)} held-out place decisions; collect "
                          "more data for the model choice")
    preds = {}
    for c in candidates:
        m = trained[c.name]
        preds[c.name] = predicted_place(m, box_inputs(m, test_ds, dec.row, goals, pick))
    timed = [preds[c.name] for c in candidates if c.target == "place_s"]
    if not timed:
        raise ChoiceError("the model choice needs at least one candidate of the place_s "
                          "target (its control variate)")
    q = np.mean(timed, axis=0)
    est = {c.name: doubly_robust(greedy_choice(trained[c.name], preds[c.name]), dec, q)
           for c in candidates}
    heur = {k: doubly_robust(v, dec, q)
            for k, v in heuristic_choices(test_ds, dec, goals, pick).items()}
    logged = float(dec.place_s.mean())
    order = sorted(candidates, key=lambda c: est[c.name].value_s)
    best = order[0]
    runner = order[1] if len(order) > 1 else None
    rows = {}
    for c in candidates:
        m = trained[c.name]
        e = est[c.name]
        rows[c.name] = {**asdict(c), "horizon_s": round(c.horizon_s(w_place), 3),
                        **e.to_json(),
                        "diff_vs_chosen_s": round(e.value_s - est[best.name].value_s, 4),
                        "diff_se_s": (round(paired_se(e, est[best.name], dec.run), 4)
                                      if c is not best else 0.0),
                        "test_mse": round(float(m.meta["test_mse"]), 6),
                        "val_mse": round(float(m.meta["val_mse"]), 6)}
    bh = min(heur, key=lambda k: heur[k].value_s)
    d_h = heur[bh].value_s - est[best.name].value_s
    se_h = paired_se(heur[bh], est[best.name], dec.run)
    why = (f"{best.name} ({best.features} inputs, target {best.target}"
           + (f", w {best.horizon_s(w_place):.1f} s" if best.target == "mean_s" else "")
           + f", {best.hidden_layers} layers" + (f", {best.ensemble} networks"
                                                 if best.ensemble > 1 else "")
           + f"): its greedy choices have the shortest estimated place time on the "
           f"{len(dec.row)} held-out decisions, {est[best.name].value_s:.2f} s")
    if runner is not None:
        why += (f", {est[runner.name].value_s - est[best.name].value_s:+.2f} s for the next, "
                f"{runner.name} (standard error "
                f"{paired_se(est[runner.name], est[best.name], dec.run):.2f} s)")
    why += (f"; the best layout heuristic there, {bh}, {heur[bh].value_s:.2f} s "
            f"({d_h:+.2f} s, standard error {se_h:.2f} s); the logged random choices "
            f"{logged:.2f} s")
    report = {"method": "doubly robust off-policy estimate of each candidate's greedy place "
                        "time on held-out runs (runtime/learning/choice.py)",
              "chosen": best.name, "why": why,
              "holdout_runs": [int(r) for r in test_runs],
              "decisions": int(len(dec.row)), "place_median_s": round(w_place, 3),
              "logged_place_s": round(logged, 4),
              "candidates": rows,
              "heuristics": {k: v.to_json() for k, v in heur.items()},
              "learned_vs_best_heuristic_s": round(-d_h, 4),
              "learned_vs_best_heuristic_se_s": round(se_h, 4)}
    if log:
        log(f"model choice: {why}")
    return Choice(best, best.horizon_s(w_place), report, goal_sigma_m)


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
