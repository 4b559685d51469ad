"""Off-policy evaluation: each policy's place time per decision and exec time per task, estimated
from a recorded collection alone, without a simulator (what an integrator has on a real cell).

A collection (``hrc-cell collect``, ``hrc-cell run --mode collect``) records each decision in
its ``events.jsonl``: the state it was taken in, the available boxes, the chosen one and the
probability the collecting policy gave every available box (random: uniform; a heuristic with
an exploration share: 1 - epsilon for its box and epsilon / (n - 1) for each other, epsilon the
share *in force* at that decision, 0 where the exploration window was full), then the task's
``task_end`` with its pick and place durations (runtime/collect.py). :func:`load_decisions`
reads them; :func:`estimate` evaluates a target policy on them.

The estimators. For decision i with logged box a_i, logging probabilities mu_i, place time r_i
and the target's probabilities pi_i (one-hot for a deterministic policy, computed by running
the policy on the recorded state), the weight is w_i = pi_i(a_i) / mu_i(a_i).

* ``ips``: the self-normalized inverse propensity estimate sum w_i r_i / sum w_i (Hajek).
  Normalizing costs a bias of order 1/n and removes the variance the raw weights' mean adds
  (on a random log of four boxes a deterministic target's weights are 0 or 4).
* ``dr`` (default): doubly robust, the model's predicted place time q_i(a) as the control
  variate: mean_i sum_a pi_i(a) q_i(a) + sum w_i (r_i - q_i(a_i)) / sum w_i. Its expectation
  does not depend on q being right (the propensities are known exactly), only its variance
  does. q: a model of target ``place_s`` predicts the place time directly; a model of target
  ``mean_s`` (the mean s over its horizon) is converted: the box's place motion at full speed
  (from the cell's geometry) divided by the predicted mean s (at least 0.05), a rough control
  variate but an unbiased estimate still; without a model, or at a decision whose operation is
  unknown, q is the box's mean logged place time.

A target that puts the logging policy's probabilities on every decision (e.g. random on a
random log) is on-policy: both methods return the logged mean. A deterministic target that
matches the logged choice at every decision of equal propensities (a random log of variant 1)
gets the logged mean too: all its weights are equal. A target whose choices are never logged
(zero overlap: every weight 0) is refused (:class:`OPEError`). The effective sample size
(sum w)^2 / sum w^2 says how many decisions the estimate really rests on; ``support`` is the
share of decisions where every box the target may choose had a positive logging probability
(below 1, e.g. where the exploration window was full, the estimate is biased towards the
decisions that had it).

The interval: a normal (Student t) interval from a cluster-robust variance. The decisions of one
run are not independent (the operator's state carries over from one task to the next), so the
estimator's linearization (its influence value per decision) is summed per cluster and the
variance is G/(G-1) sum_g S_g^2 / n^2 over the G clusters, with t quantiles of G - 1 degrees of
freedom. The clusters are the runs (a collection's run is 40 tasks, about 13 minutes; a 3-hour
collection has 13-15); a log of fewer than 10 runs (a cell controller's session is one run) is
cut into about 10 blocks of consecutive decisions of one run, which assumes the dependence is
shorter than a block. On a synthetic log whose runs carry a slow disturbance, clusters by run
cover at the stated rate, blocks of 20 decisions a few points less and single decisions far
less (tests/learning/test_ope.py, by count of seeded repeats). A run-level bootstrap was the
alternative; over 10-15 clusters the percentile bootstrap is itself noisy and slower.

What a one-step estimate does not see: a policy's effect on later decisions. It evaluates each
target at the logged states, so the operator is taken not to react to the robot's choices, and
in variant 2 the shrinking box set is the logged one, not the one the target's own choices
would have left (a policy that empties the near boxes first pays for it later; the estimate
does not). Round-robin, which depends on its own previous choices, is evaluated on its own
replayed sequence of choices per run (its memory follows its choices, not the logged ones),
under that same assumption; the result's notes say so.

Measured against the simulator (``hrc-cell evaluate``, 20 runs x 40 tasks), from a 180-minute
random collection: on busy paper-real reactive -5 % and nearest-reactive +4 to +6 % (dr / ips),
outside their intervals: the one-step blind spot above (a policy's own choices set when its
next decisions come, at which moment of the operator's cycle); on paper-real-calm -3.5 % (dr)
and -0.2 % (ips). Greedy with a model trained on the log itself -4 % and -11 %: optimistic (the
notes say so, :data:`IN_SAMPLE_NOTE`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from runtime.dataset import EVENTS, DatasetError
from runtime.recommend import recommendation
from runtime.scheduling import MODEL_POLICIES
from runtime.scheduling.base import BoxState, DecisionContext

METHODS = ("dr", "ips")
#: policies that cannot be evaluated from a log
NOT_FROM_LOG = {"oracle": "the oracle needs the simulated world's future, not a log"}
#: policies whose choice depends on their own earlier choices (evaluated on their own sequence)
PATH_DEPENDENT = ("round-robin",)


class OPEError(ValueError):
    """A target that cannot be estimated from this log (no overlap, a simulator-only policy)."""


@dataclass
class LoggedDecision:
    """One recorded decision with its outcome (the task's pick and place durations)."""

    run: int
    task: int
    t_s: float
    available: list[int]
    box: int
    probabilities: list[float]  # aligned with available
    policy: str  # the collecting policy
    explore_epsilon: float  # the exploration probability in force
    x_r: np.ndarray
    x_h: np.ndarray | None
    h_op: int | None
    h_op_elapsed_s: float | None
    v_h: np.ndarray | None
    fill: np.ndarray
    capacity: np.ndarray
    pick_s: float
    place_s: float
    source: str = ""  # file:line of the decision record

    @property
    def exec_time_s(self) -> float:
        return self.pick_s + self.place_s

    def propensity(self, box: int) -> float:
        """The logging probability of ``box`` (0 where it was not available)."""
        try:
            return self.probabilities[self.available.index(int(box))]
        except ValueError:
            return 0.0

    def context(self, action_goals: np.ndarray, pick_m: np.ndarray,
                variant: int = 1) -> DecisionContext:
        """The state as the policy saw it."""
        return DecisionContext(
            t_s=self.t_s, x_r=self.x_r.copy(), x_h=None if self.x_h is None else self.x_h.copy(),
            h_op=self.h_op, boxes=BoxState(self.capacity.copy(), variant, self.fill.copy()),
            action_goals=action_goals, pick_m=pick_m, h_op_elapsed_s=self.h_op_elapsed_s,
            v_h=None if self.v_h is None else self.v_h.copy())


def _vec(v: Any, n: int, where: str, path: Path, lineno: int, null_ok: bool) -> np.ndarray | None:
    if v is None and null_ok:
        return None
    if not isinstance(v, list) or len(v) != n or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        raise DatasetError(path, f"line {lineno}, field {where}",
                           f"expected {n} numbers{' or null' if null_ok else ''}, got {v!r}")
    return np.asarray(v, dtype=float)


def _parse_decision(rec: dict, path: Path, lineno: int) -> dict:
    def fail(fld: str, msg: str) -> DatasetError:
        return DatasetError(path, f"line {lineno}, field {fld}", msg)

    for k in ("run", "task", "box"):
        if not isinstance(rec.get(k), int) or isinstance(rec.get(k), bool):
            raise fail(k, f"expected an integer, got {rec.get(k)!r}")
    if not isinstance(rec.get("t_s"), int | float):
        raise fail("t_s", f"expected a number, got {rec.get('t_s')!r}")
    avail = rec.get("available")
    if not isinstance(avail, list) or not avail or not all(
            isinstance(a, int) and not isinstance(a, bool) for a in avail):
        raise fail("available", f"expected a non-empty list of box indices, got {avail!r}")
    if len(set(avail)) != len(avail):
        raise fail("available", f"repeated boxes {avail}")
    if rec["box"] not in avail:
        raise fail("box", f"box {rec['box']} is not among the available {avail}")
    probs = rec.get("probabilities")
    if not isinstance(probs, list) or len(probs) != len(avail) or not all(
            isinstance(p, int | float) and not isinstance(p, bool) and 0.0 <= p <= 1.0
            for p in probs):
        raise fail("probabilities", f"expected {len(avail)} probabilities in [0, 1] (one per "
                   f"available box), got {probs!r}")
    if abs(sum(probs) - 1.0) > 1e-3:
        raise fail("probabilities", f"sum to {sum(probs):.6f}, not 1")
    if probs[avail.index(rec["box"])] <= 0.0:
        raise fail("probabilities", f"the chosen box {rec['box']} has probability 0")
    if not isinstance(rec.get("policy"), str):
        raise fail("policy", "missing or not a string")
    eps = rec.get("explore_epsilon", 0.0)
    if not isinstance(eps, int | float) or not 0.0 <= eps <= 1.0:
        raise fail("explore_epsilon", f"expected a number in [0, 1], got {eps!r}")
    st = rec.get("state")
    if not isinstance(st, dict):
        raise fail("state", "missing or not an object")
    cap = st.get("capacity")
    if not isinstance(cap, list) or not cap:
        raise fail("state.capacity", f"expected a list of integers, got {cap!r}")
    nb = len(cap)
    fill = _vec(st.get("fill"), nb, "state.fill", path, lineno, False)
    capv = _vec(cap, nb, "state.capacity", path, lineno, False)
    if max(avail) >= nb or min(avail) < 0:
        raise fail("available", f"boxes {avail} outside the {nb} boxes of state.capacity")
    if sorted(avail) != [int(i) for i in np.flatnonzero(fill < capv)]:
        raise fail("available", f"{avail} is not the set of boxes with room in state.fill "
                   f"{fill.astype(int).tolist()} / capacity {capv.astype(int).tolist()}")
    h_op = st.get("h_op")
    if h_op is not None and (not isinstance(h_op, int) or isinstance(h_op, bool)):
        raise fail("state.h_op", f"expected an integer or null, got {h_op!r}")
    el = st.get("h_op_elapsed_s")
    if el is not None and not isinstance(el, int | float):
        raise fail("state.h_op_elapsed_s", f"expected a number or null, got {el!r}")
    return {"run": rec["run"], "task": rec["task"], "t_s": float(rec["t_s"]),
            "available": list(avail), "box": rec["box"],
            "probabilities": [float(p) for p in probs], "policy": rec["policy"],
            "explore_epsilon": float(eps),
            "x_r": _vec(st.get("x_r"), 3, "state.x_r", path, lineno, False),
            "x_h": _vec(st.get("x_h"), 3, "state.x_h", path, lineno, True),
            "h_op": None if h_op is None or h_op < 0 else h_op,
            "h_op_elapsed_s": None if el is None else float(el),
            "v_h": _vec(st.get("v_h"), 2, "state.v_h", path, lineno, True),
            "fill": fill.astype(int), "capacity": capv.astype(int),
            "source": f"{path}:{lineno}"}


def load_decisions(data_dir: str | Path) -> list[LoggedDecision]:
    """The logged decisions of a data set whose task ended, in recorded order.

    Each ``decision`` record is paired with the next ``task_end`` of the same run and task (a
    decision whose task did not end, a fault or the end of the recording, is left out).
    Raises :class:`~runtime.dataset.DatasetError` naming the file and line of a malformed record,
    or the file when it holds no decision records (a collection recorded before they were)."""
    path = Path(data_dir) / EVENTS
    if not path.exists():
        raise DatasetError(path, "(file)", "missing: no events recorded, so no decisions to "
                           "evaluate policies from")
    lines = path.read_text().split("\n")
    last = max((i for i, v in enumerate(lines) if v.strip()), default=-1)
    pending: dict[tuple[int, int], dict] = {}
    out: list[LoggedDecision] = []
    n_dec = 0
    for i, line in enumerate(lines):
        lineno = i + 1
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            if i == last:  # a partial last line: the recording was interrupted
                break
            raise DatasetError(path, f"line {lineno}", f"invalid JSON: {e.msg}") from None
        if not isinstance(rec, dict):
            raise DatasetError(path, f"line {lineno}", "expected a JSON object")
        kind = rec.get("kind")
        if kind == "decision":
            d = _parse_decision(rec, path, lineno)
            pending[(d["run"], d["task"])] = d
            n_dec += 1
        elif kind == "task_end":
            key = (rec.get("run"), rec.get("task"))
            d = pending.pop(key, None)
            if d is None:
                continue
            et, pk = rec.get("exec_time_s"), rec.get("pick_s")
            if not isinstance(et, int | float) or not isinstance(pk, int | float):
                raise DatasetError(path, f"line {lineno}, field exec_time_s/pick_s",
                                   f"expected numbers, got {et!r} / {pk!r}")
            place = rec.get("place_s", et - pk)
            if not isinstance(place, int | float) or place < 0 or pk < 0:
                raise DatasetError(path, f"line {lineno}, field place_s",
                                   f"expected durations >= 0, got pick {pk!r} place {place!r}")
            if rec.get("box") is not None and rec["box"] != d["box"]:
                raise DatasetError(path, f"line {lineno}, field box",
                                   f"task_end says box {rec['box']}, its decision "
                                   f"({d['source']}) box {d['box']}")
            out.append(LoggedDecision(pick_s=float(pk), place_s=float(place), **d))
    if n_dec == 0:
        raise DatasetError(path, "(records)", "no decision records: this collection was "
                           "recorded without them (before hrc-cell recorded each decision's "
                           "state and probabilities); collect again to evaluate policies "
                           "off-line")
    if not out:
        raise DatasetError(path, "(records)", f"{n_dec} decision records but no task of "
                           "them ended (no matching task_end)")
    return out


# --------------------------------------------------------------------------- the control variate
def _nominal_place_s(geo, box: int, speed: float, accel: float, dwell_s: float) -> float:
    """The place motion of ``box`` at full speed: trapezoid profile per straight move."""
    pts = [np.asarray(geo.pose(geo.pick, True)[:3])]
    total = 0.0
    for st in geo.place_steps(box):
        if not st.pose:
            total += float(st.duration_s)
            continue
        p = np.asarray(st.pose[:3])
        d = float(np.linalg.norm(p - pts[-1]))
        pts.append(p)
        total += d / speed + speed / accel if d > speed * speed / accel else 2 * math.sqrt(
            d / accel)
    return total


class PlaceTimeModel:
    """q(x, a): the predicted place time of each available box at a logged decision (module
    doc): from a ``place_s`` model, a ``mean_s`` model converted, or the boxes' logged means."""

    def __init__(self, decisions: list[LoggedDecision], model=None, cfg=None) -> None:
        nb = len(decisions[0].capacity)
        sums, counts = np.zeros(nb), np.zeros(nb)
        for d in decisions:
            sums[d.box] += d.place_s
            counts[d.box] += 1
        overall = float(sums.sum() / counts.sum())
        self.box_mean = np.where(counts > 0, sums / np.maximum(counts, 1), overall)
        self.model = model
        self.kind = "box means" if model is None else getattr(model, "target", "mean_s")
        self.nominal = None
        if model is not None and self.kind != "place_s":
            if cfg is None:
                raise ValueError("a mean_s model as the control variate needs the cell (cfg)")
            from runtime.tasks import CellGeometry

            geo = CellGeometry(cfg.robot)
            rc = cfg.robot
            self.nominal = np.array([_nominal_place_s(geo, b, rc.speed_mps, rc.accel_mps2, 0.0)
                                     for b in range(nb)])

    def __call__(self, d: LoggedDecision, goals: np.ndarray) -> np.ndarray:
        avail = d.available
        m = self.model
        if m is None or d.h_op is None or not 0 <= d.h_op < len(m.goal_table.mu):
            return self.box_mean[avail]
        from runtime.learning.features import model_inputs

        g_h = m.goal_table.mu[d.h_op]
        x_h = g_h if d.x_h is None else d.x_h.astype(np.float32)
        X, _ = model_inputs(m, d.x_r, x_h, goals[avail], g_h, d.v_h, d.h_op_elapsed_s)
        pred = np.asarray(m.predict(X), dtype=float)
        if self.kind == "place_s":
            return pred
        return self.nominal[avail] / np.clip(pred, 0.05, 1.0)


# --------------------------------------------------------------------------- the estimate
@dataclass
class OPEResult:
    policy: str
    method: str
    n: int  # decisions
    place_s: float  # estimated place time per decision
    exec_time_s: float  # the logged mean pick time + place_s
    se_s: float  # standard error (of both: the pick mean's share included in exec's)
    exec_se_s: float
    ci_s: tuple[float, float]  # exec time interval
    place_ci_s: tuple[float, float]
    level: float
    ess: float
    matched: int  # decisions where the target gave the logged box a positive probability
    support: float
    clusters: int
    logged_place_s: float
    logged_exec_time_s: float
    control_variate: str | None
    notes: list[str] = field(default_factory=list)
    influence: np.ndarray | None = field(default=None, repr=False)  # of exec, per decision
    cluster_ids: np.ndarray | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        r = 4
        return {"policy": self.policy, "method": self.method, "decisions": self.n,
                "place_s": round(self.place_s, r), "exec_time_s": round(self.exec_time_s, r),
                "exec_time_ci_s": [round(v, r) for v in self.ci_s],
                "place_ci_s": [round(v, r) for v in self.place_ci_s],
                "exec_time_se_s": round(self.exec_se_s, r), "level": self.level,
                "interval": f"t interval ({self.clusters - 1} df), cluster-robust over "
                            f"{self.clusters} clusters (runs, or blocks of one run)",
                "ess": round(self.ess, 1), "matched": self.matched,
                "support": round(self.support, 4), "clusters": self.clusters,
                "logged_place_s": round(self.logged_place_s, r),
                "logged_exec_time_s": round(self.logged_exec_time_s, r),
                "control_variate": self.control_variate, "notes": list(self.notes)}


def _clusters(decisions: list[LoggedDecision], block: int | None) -> np.ndarray:
    """Cluster ids: the runs, or blocks of ``block`` consecutive decisions of one run (None:
    the runs when there are at least 10, else about 10 blocks; module doc)."""
    if block is None:
        runs = len({d.run for d in decisions})
        block = len(decisions) if runs >= 10 else max(1, math.ceil(len(decisions) / 10))
    ids = np.zeros(len(decisions), dtype=int)
    g, prev_run, k = -1, None, 0
    for i, d in enumerate(decisions):
        if d.run != prev_run or k >= block:
            g += 1
            k = 0
            prev_run = d.run
        ids[i] = g
        k += 1
    return ids


def cluster_se(influence: np.ndarray, cluster_ids: np.ndarray) -> tuple[float, int]:
    """Cluster-robust standard error of a mean-like estimate from its influence values
    (module doc), and the number of clusters."""
    n = len(influence)
    s = np.bincount(cluster_ids, weights=influence)
    g = len(s)
    if g < 2:
        return math.inf, g
    return float(math.sqrt(g / (g - 1) * float((s ** 2).sum()) / n ** 2)), g


def _t(level: float, df: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.5 + level / 2, df)) if df >= 1 else math.inf


def _target_probs(name: str, policy, d: LoggedDecision, goals, pick_m, variant) -> np.ndarray:
    ctx = d.context(goals, pick_m, variant)
    f = getattr(policy, "probabilities", None)
    if f is not None:
        return np.asarray(f(d.available), dtype=float)
    a = int(policy.select(ctx).action)
    if a not in d.available:
        raise OPEError(f"policy {name} chose box {a}, which was not available at {d.source}")
    return np.array([1.0 if b == a else 0.0 for b in d.available])


def estimate(decisions: list[LoggedDecision], policy: str | Callable[..., Any], model=None,
             method: str = "dr", cfg=None, level: float = 0.95,
             block: int | None = None) -> OPEResult:
    """The target ``policy``'s place time per decision and exec time per task on the logged
    decisions (module doc), with a ``level`` interval.

    ``policy``: a name :func:`runtime.scheduling.make_policy` knows (``greedy`` and the
    monte-carlo ones need ``model``), or a factory ``f(run) -> Policy`` called once per run of
    the log (a policy object's state then follows its own choices through the run). ``cfg``:
    the cell the log was recorded on (its boxes' and pick point's positions), required, e.g.
    ``runtime.dataset.dataset_cell(DIR)``. ``model``: for the learned targets and, with
    ``method="dr"``, the control variate. ``block``: the clusters of the interval (None: the
    runs, or blocks when there are fewer than 10; module doc). Raises :class:`OPEError` for a
    target that cannot be estimated (zero overlap, the oracle)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, not {method!r}")
    if not decisions:
        raise OPEError("no logged decisions")
    if cfg is None:
        raise ValueError("estimate needs the cell the log was recorded on (cfg)")
    from runtime.tasks import CellGeometry

    geo = CellGeometry(cfg.robot)
    goals, pick_m = np.asarray(geo.boxes), np.asarray(geo.pick)
    if len(goals) != len(decisions[0].capacity):
        raise OPEError(f"the log has {len(decisions[0].capacity)} boxes, the cell "
                       f"{cfg.name} {len(goals)}")
    variant = int(getattr(cfg, "variant", 1))
    notes: list[str] = ["one-step estimate: each decision at its logged state; a policy's effect "
                        "on later decisions (the operator's reaction, variant 2's shrinking box "
                        "set) is not seen"]
    if isinstance(policy, str):
        name = policy
        if name in NOT_FROM_LOG:
            raise OPEError(f"policy {name}: {NOT_FROM_LOG[name]}")
        from runtime.scheduling import make_policy

        def factory(run: int, _n=name):
            return make_policy(_n, cfg, model=model, seed=run)
    else:
        factory = policy
        name = getattr(factory(decisions[0].run), "name", "policy")
    if name in PATH_DEPENDENT:
        notes.append(f"{name} depends on its own earlier choices: evaluated on its own replayed "
                     "sequence of choices per run, assuming the cell's state (the operator, "
                     "the boxes' fill) does not depend on them")
    n = len(decisions)
    w = np.zeros(n)
    r = np.array([d.place_s for d in decisions])
    pick = np.array([d.pick_s for d in decisions])
    on_policy = True
    support = 0
    pis: list[np.ndarray] = []
    pol, run = None, None
    for i, d in enumerate(decisions):
        if d.run != run:
            pol, run = factory(d.run), d.run
        pi = _target_probs(name, pol, d, goals, pick_m, variant)
        mu = np.asarray(d.probabilities, dtype=float)
        pis.append(pi)
        on_policy = on_policy and bool(np.allclose(pi, mu, atol=1e-6))
        support += bool(pi[mu <= 0].sum() <= 1e-12)
        j = d.available.index(d.box)
        w[i] = pi[j] / mu[j]
    matched = int((w > 0).sum())
    sw = float(w.sum())
    if sw <= 0.0:
        raise OPEError(f"policy {name}: zero overlap with the log: it never chooses the box the "
                       f"collecting policy chose at any of the {n} decisions, so the log says "
                       "nothing about it (collect with more exploration)")
    ess = sw * sw / float((w * w).sum())
    cv = None
    if on_policy:
        place = float(r.mean())
        phi_place = r - place
        notes.append("on-policy: the target is the collecting policy, the logged mean")
    elif method == "ips":
        place = float((w * r).sum() / sw)
        phi_place = w * (r - place) / (sw / n)
    else:
        q = PlaceTimeModel(decisions, model, cfg)
        cv = q.kind
        dm = np.empty(n)
        q_logged = np.empty(n)
        for i, d in enumerate(decisions):
            qi = q(d, goals)
            dm[i] = float(pis[i] @ qi)
            q_logged[i] = qi[d.available.index(d.box)]
        res = r - q_logged
        corr = float((w * res).sum() / sw)
        place = float(dm.mean()) + corr
        phi_place = (dm - dm.mean()) + w * (res - corr) / (sw / n)
    if support < n:
        notes.append(f"the logging policy could not choose the target's box at {n - support} "
                     f"of {n} decisions (e.g. the exploration window was full): the estimate "
                     "rests on the others")
    if ess < 30:
        notes.append(f"effective sample size {ess:.1f}: the log hardly covers this policy")
    cl = _clusters(decisions, block)
    phi_exec = phi_place + (pick - pick.mean())
    se_place, g = cluster_se(phi_place, cl)
    se_exec, _ = cluster_se(phi_exec, cl)
    tq = _t(level, g - 1)
    ex = float(pick.mean()) + place
    return OPEResult(
        policy=name, method=method, n=n, place_s=place, exec_time_s=ex, se_s=se_place,
        exec_se_s=se_exec, ci_s=(ex - tq * se_exec, ex + tq * se_exec),
        place_ci_s=(place - tq * se_place, place + tq * se_place), level=level, ess=ess,
        matched=matched, support=support / n, clusters=g, logged_place_s=float(r.mean()),
        logged_exec_time_s=float((pick + r).mean()), control_variate=cv, notes=notes,
        influence=phi_exec, cluster_ids=cl)


def compare(a: OPEResult, b: OPEResult) -> tuple[float, float]:
    """a's estimated exec time per task minus b's [s] on the same log, and its cluster-robust
    standard error (the two estimates are correlated: same decisions)."""
    if a.influence is None or b.influence is None or len(a.influence) != len(b.influence):
        raise ValueError("compare needs two estimates on the same log")
    se, _ = cluster_se(a.influence - b.influence, a.cluster_ids)
    return a.exec_time_s - b.exec_time_s, se


def recommend(results: dict[str, OPEResult]) -> dict:
    """Which policy for this cell from the log, by the rule of
    :func:`runtime.recommend.recommendation`: the best learned policy against the best heuristic
    (random, round-robin, reactive, nearest-reactive), the heuristic kept unless the learned one
    is faster by more than 2 standard errors of the difference. Same keys as there, and
    ``more_data_factor``: where the heuristic is kept although the learned policy's estimate
    is the faster one, how many times as long a collection would make that difference 2
    standard errors if it holds (the standard error falls as one over the square root of the
    decisions): ``(2 se / difference)^2``, else None."""
    rec = recommendation({k: v.exec_time_s for k, v in results.items()},
                         lambda a, b: compare(results[a], results[b]),
                         " (estimated from the log)")
    rec["more_data_factor"] = None
    diff, se = rec.get("margin_s"), rec.get("margin_se_s")
    if rec.get("heuristic_as_good") and diff is not None and se and 0 < diff <= 2.0 * se:
        f = round((2.0 * se / diff) ** 2, 1)
        rec["more_data_factor"] = f
        n = results[rec["best_learned"]].n
        if f <= MORE_DATA_PRACTICAL:
            rec["text"] += (f" The log cannot tell them apart yet: {rec['best_learned']}'s "
                            f"estimate is {diff:.2f} s per task faster; a collection about "
                            f"{f:.1f}x as long (~{int(round(f * n))} decisions, this one "
                            f"has {n}) would show it at 2 standard errors, if the "
                            "difference holds.")
        else:
            rec["text"] += (f" {rec['best_learned']}'s estimate is {diff:.2f} s per task "
                            f"faster, a difference that would need a collection over "
                            f"{MORE_DATA_PRACTICAL:g}x as long to show: in practice as good.")
    return rec


#: up to how many times the log's length ``recommend`` suggests collecting more
MORE_DATA_PRACTICAL = 10.0


def format_table(results: dict[str, OPEResult], title: str) -> str:
    lines = [title, f"{'policy':<20} {'exec s/task':>11} {'interval':>17} {'place s':>8} "
             f"{'ESS':>7} {'support':>8}"]
    for k, v in results.items():
        lines.append(f"{k:<20} {v.exec_time_s:>11.2f} [{v.ci_s[0]:>6.2f}, {v.ci_s[1]:>6.2f}] "
                     f"{v.place_s:>8.2f} {v.ess:>7.1f} {v.support:>8.2f}")
    notes = []
    for v in results.values():
        for m in v.notes:
            line = f"{v.policy}: {m}" if not m.startswith("one-step") else m
            if line not in notes:
                notes.append(line)
    return "\n".join(lines + [f"note: {m}" for m in notes])


IN_SAMPLE_NOTE = ("the model was trained on this log: a policy that decides with it is "
                  "estimated optimistically (it prefers the boxes whose logged outcomes the model "
                  "has learned), its interval too narrow; estimate it on a collection it was not "
                  "trained on (greedy against the simulator, measured: -4 % on busy "
                  "paper-real's training log and -11 % on paper-real-calm's; -5 % to +8 % "
                  "on collections it was not trained on)")


def trained_on(model, data: str | Path) -> bool:
    """Whether ``model`` was trained on the data set in ``data`` (its model.json's data path
    or fingerprint)."""
    info = (getattr(model, "meta", None) or {}).get("data") or {}
    if info.get("path") and Path(info["path"]).resolve() == Path(data).resolve():
        return True
    if info.get("fingerprint"):
        from runtime.dataset import load_dataset

        try:
            return load_dataset(data).fingerprint() == info["fingerprint"]
        except (DatasetError, OSError):
            return False
    return False


#: what ``hrc-cell evaluate --data`` estimates unless told (greedy with a model)
DEFAULT_POLICIES = ("random", "round-robin", "reactive", "nearest-reactive", "greedy")


def evaluate_log(data: str | Path, policies: list[str], model_dir: str | None = None,
                 method: str = "dr", json_path: str | None = None, scenario: str | None = None,
                 variant: int | None = None, policies_given: bool = True,
                 level: float = 0.95) -> tuple[dict[str, OPEResult], str]:
    """``hrc-cell evaluate --data``: every policy estimated from the collection in ``data``,
    the table, the recommendation (and ``json_path`` written). The cell is the data set's
    (:func:`runtime.dataset.dataset_cell`) unless ``scenario`` names one."""
    from runtime.config import load_scenario
    from runtime.dataset import dataset_cell, read_meta

    meta = read_meta(data)
    cfg = load_scenario(scenario) if scenario else dataset_cell(data)
    decisions = load_decisions(data)
    if variant is not None and variant != cfg.variant:
        raise ValueError(f"--variant {variant}: the collection in {data} was recorded in "
                         f"variant {cfg.variant}, and a log is evaluated in its own variant")
    model = None
    if model_dir:
        from runtime.learning.model import SlowdownModel

        model = SlowdownModel.load(model_dir, cfg)
    if not policies_given:
        policies = [p for p in DEFAULT_POLICIES if p != "greedy" or model is not None]
    results: dict[str, OPEResult] = {}
    for name in policies:
        results[name] = estimate(decisions, name, model=model, method=method, cfg=cfg,
                                 level=level)
    if model is not None and trained_on(model, data):
        for name, r in results.items():
            if name in MODEL_POLICIES:
                r.notes.append(IN_SAMPLE_NOTE)
    logged = sorted({d.policy for d in decisions})
    title = (f"{cfg.name}, variant {cfg.variant}: off-policy estimates ({method}) from "
             f"{len(decisions)} logged decisions of {', '.join(logged)} in {data}, "
             f"{int(level * 100)} % intervals")
    rec = recommend(results)
    if any(IN_SAMPLE_NOTE in r.notes for r in results.values()):
        rec["in_sample"] = True
        rec["text"] += (" Not to be trusted for the learned policies: the model was trained on "
                        "this log (see the note).")
    text = format_table(results, title) + ("\n" + rec["text"] if rec["text"] else "")
    if json_path:
        doc = {"data": str(data), "scenario": meta["scenario"], "variant": cfg.variant,
               "method": method, "model": model_dir, "decisions": len(decisions),
               "logged_policies": logged,
               "policies": {k: v.to_json() for k, v in results.items()},
               "recommendation": rec}
        p = Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(doc, indent=2) + "\n")
    return results, text
