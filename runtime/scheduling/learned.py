"""The paper's learned schedulers: greedy (Alg. 1) and Monte Carlo (Alg. 2-4).

Both ask the slowdown model for the mean s over the horizon that follows a candidate action,
from the features [x_r, x_h, g_r, g_h.mu]. When the tracker has no fresh human estimate, both
use the documented conservative substitute: the human is taken to be at the mean of the
current operation's goal (mu[h_op]); with no operation known either, they fall back to
round-robin. The decision's ``info["fallback"]`` says which.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from runtime.learning.features import future_inputs, model_inputs
from runtime.scheduling.base import Decision, DecisionContext, require_available
from runtime.scheduling.baselines import RoundRobinPolicy


def _observed_human(ctx: DecisionContext, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                      str | None]:
    """(x_h, g_h) to feed the model, and the fallback used (None when observed)."""
    if ctx.h_op is None or not (0 <= ctx.h_op < len(mu)):
        return None, None, "no operation known"
    g_h = mu[ctx.h_op]
    if ctx.x_h is None:
        return g_h, g_h, "human estimate stale: assumed at the operation's goal"
    return np.asarray(ctx.x_h, dtype=np.float32), g_h, None


def _score(model, pred: np.ndarray) -> np.ndarray:
    """Predictions as scores to maximize (a mean s as it is, a time negated)."""
    f = getattr(model, "score", None)
    return pred if f is None else f(pred)


def _round_robin_fallback(rr: RoundRobinPolicy, ctx: DecisionContext, why: str) -> Decision:
    d = rr.select(ctx)
    d.info["fallback"] = f"round-robin ({why})"
    return d


class GreedyPolicy:
    """Alg. 1: predict the mean s of every available action in one batched call, take argmax
    (a model of the place_s target: the shortest predicted place; scores are then minus the
    predicted seconds).

    With ``anchor`` (a heuristic policy) and ``margin`` > 0: the anchor's box unless the model
    predicts another one better by more than ``margin`` of the anchor's prediction (a time
    ``margin`` x shorter, a mean s ``margin`` x higher). What the model is unsure of (small
    predicted differences, within its error) then follows the heuristic, and the learned
    policy departs from it only where it predicts a clear gain: on a cell where the heuristic
    is already near the best, small model errors no longer make it lose, in the spirit of
    safe policy improvement over a baseline (Laroche et al. 2019, SPIBB).
    ``info["anchored"]`` says whether the anchor's box was kept over the model's argmax."""

    name = "greedy"
    decide_at = "end_of_pick"

    def __init__(self, model, anchor=None, margin: float = 0.0) -> None:
        self.model = model
        self.anchor = anchor
        self.margin = float(margin)
        self._rr = RoundRobinPolicy()

    def select(self, ctx: DecisionContext) -> Decision:
        avail = require_available(ctx)
        x_h, g_h, fallback = _observed_human(ctx, self.model.goal_table.mu)
        if x_h is None:
            return _round_robin_fallback(self._rr, ctx, fallback)
        X, notes = model_inputs(self.model, ctx.x_r, x_h, ctx.action_goals[avail], g_h,
                                ctx.v_h, ctx.h_op_elapsed_s)
        pred = _score(self.model, self.model.predict(X))
        scores = np.full(len(ctx.action_goals), np.nan)
        scores[avail] = pred
        best = avail[int(np.argmax(pred))]
        d = Decision(best, scores)
        if self.anchor is not None and self.margin > 0.0:
            a = int(self.anchor.select(ctx).action)
            if a != best and a in avail:
                gain = float(scores[best] - scores[a])  # > 0: the model prefers best
                ref = abs(float(scores[a])) or 1.0
                if gain <= self.margin * ref:
                    d = Decision(a, scores)
                    d.info["anchored"] = True
        if fallback or notes:
            d.info["fallback"] = "; ".join([fallback] * bool(fallback) + notes)
        return d


#: ``greedy-anchored``'s margin (GreedyPolicy): chosen on the tuning cells (docs/results/
#: generalization.md, "Anchored greedy"), not on the held-out ones
ANCHOR_MARGIN = 0.03


def anchor_of(model) -> str:
    """The heuristic ``greedy-anchored`` keeps to: the one of reactive and nearest-reactive
    whose place time the model choice estimated shortest on the cell's held-out decisions
    (``model.json["choice"]["heuristics"]``, runtime/learning/choice.py); nearest-reactive
    when the model has no such record."""
    h = ((getattr(model, "meta", None) or {}).get("choice") or {}).get("heuristics") or {}
    est = {k: v.get("place_s") for k, v in h.items()
           if k in ("reactive", "nearest-reactive") and isinstance(v, dict)
           and isinstance(v.get("place_s"), (int, float))}
    return min(est, key=est.get) if est else "nearest-reactive"


HUMAN_MODELS = ("uniform", "operations")
ROLLOUT_POLICIES = ("random", "greedy")


class MonteCarloPolicy:
    """Alg. 2-4 with batched rollouts.

    For every available first action a: reward r0 = NN(x_r, x_h, g_r(a), g_h) from the observed
    state, then random rollouts: at each depth a random available action (variant 2's shrinking
    set is tracked per rollout), a human goal j drawn uniformly from the goal table,
    x_h ~ N(mu_j, sigma_j) in the horizontal plane, reward NN(x_r', x_h, g_r, mu_j); a rollout ends
    when no action is left or at ``max_depth``. The value of a is r0 + sum_d gamma^d r_d averaged
    over rollouts (the paper's Alg. 2 writes the discount over rollout iterations; we discount
    over depth, the usual return, and say so). x_r' is where the robot starts each place action:
    the pick point in this cell, since every place ends back above it.

    Speed: the reward of a rollout step depends only on (x_h, g_h = mu_j, g_r) because every
    place action starts at the pick point, so each decision first draws a pool of ``pool``
    human states per goal, x_h ~ N(mu_j, sigma_j), and evaluates the network ONCE on the whole
    pool x every box (one batched numpy call). A rollout step then draws (j, pool index, random
    available box) and looks its reward up: rollouts cost integer indexing, not network calls,
    and run in vectorized chunks until the time budget is spent (anytime); the best mean wins.
    Rollout r uses the same random numbers under every first action (common random numbers),
    so a short budget already separates actions whose values differ little. Each decision
    draws from its own generator, seeded by (``seed``, how many decisions came before), so a
    decision that was cancelled half way (a pause) does not shift the ones after it, and a
    decision given ``ctx.budget_rollouts`` (a replay: the count it reached live) is the live one.

    Two departures from the paper, off by default (``monte-carlo-ops`` turns both on):
    ``human="operations"`` draws the operation at each future task from the operation model
    learned from the buttons (runtime/learning/opmodel.py: the current operation goes on for a
    duration longer than the time already spent in it, then the observed transitions), instead
    of uniformly; ``rollout="greedy"`` takes the best open box for the sampled human state at
    each step instead of a random one, so saving a good box for later is worth something.
    """

    name = "monte-carlo"
    decide_at = "start_of_pick"

    def __init__(self, model, budget_s: float = 4.0, discount: float = 0.9, max_depth: int = 4,
                 chunk: int = 2048, seed: int = 0, max_rollouts: int | None = None,
                 pool: int = 512, decide_at: str = "start_of_pick",
                 human: str = "uniform", rollout: str = "random", cycle: bool = False) -> None:
        if decide_at not in ("start_of_pick", "end_of_pick"):
            raise ValueError(f"decide_at must be start_of_pick or end_of_pick, not {decide_at!r}")
        if human not in HUMAN_MODELS:
            raise ValueError(f"human must be one of {', '.join(HUMAN_MODELS)}, not {human!r}")
        ops = getattr(model, "operations", None)
        if human == "operations" and (ops is None or not ops.usable):
            where = getattr(model, "path", None) or "the model"
            raise ValueError(f"{where}: no usable operation model (trained before it existed, "
                             "or too little data); retrain, or use the uniform human model")
        if rollout not in ROLLOUT_POLICIES:
            raise ValueError(f"rollout must be one of {', '.join(ROLLOUT_POLICIES)}, "
                             f"not {rollout!r}")
        self.human = human
        self.rollout = rollout
        self.cycle = cycle
        self.decide_at = decide_at
        self.model = model
        self.pool = pool
        self.budget_s = budget_s
        self.discount = discount
        self.max_depth = max_depth
        self.chunk = chunk
        self.max_rollouts = max_rollouts
        self.seed = seed
        self._decisions = 0  # select() calls so far: the second half of each decision's seed
        self._rr = RoundRobinPolicy()
        self.last_rollouts = 0

    def select(self, ctx: DecisionContext) -> Decision:
        avail = require_available(ctx)
        gt = self.model.goal_table
        x_h, g_h, fallback = _observed_human(ctx, gt.mu)
        if x_h is None:
            return _round_robin_fallback(self._rr, ctx, fallback)
        goals = np.asarray(ctx.action_goals, dtype=np.float32)
        A = len(avail)
        X, notes = model_inputs(self.model, ctx.x_r, x_h, goals[avail], g_h, ctx.v_h,
                                ctx.h_op_elapsed_s)
        root = _score(self.model, self.model.predict(X))
        if notes:
            fallback = "; ".join([fallback] * bool(fallback) + notes)
        if A == 1:
            s = np.full(len(goals), np.nan)
            s[avail] = root
            return Decision(avail[0], s, {"rollouts": 0})
        rng = np.random.default_rng([self.seed, self._decisions])
        self._decisions += 1
        fixed = ctx.budget_rollouts  # a rollout count instead of the time budget (replay)
        deadline = math.inf if fixed is not None else time.perf_counter() + self.budget_s
        limit = fixed // A if fixed is not None else self.max_rollouts
        table = self._reward_table(rng, np.asarray(ctx.pick_m, dtype=np.float32), goals)
        depth, discount = self._horizon(ctx)
        sums = np.zeros(A)
        count = 0
        while True:
            sums += self._rollouts(rng, avail, ctx, table, depth, discount)
            count += self.chunk
            if time.perf_counter() >= deadline:
                break
            if limit is not None and count >= limit:
                break
        self.last_rollouts = count * A
        value = root + sums / count
        scores = np.full(len(goals), np.nan)
        scores[avail] = value
        d = Decision(avail[int(np.argmax(value))], scores, {"rollouts": count * A})
        if fallback:
            d.info["fallback"] = fallback
        return d

    def _reward_table(self, rng: np.random.Generator, x_start: np.ndarray,
                      goals: np.ndarray) -> np.ndarray:
        """(J, pool, n_boxes) predicted reward of placing into each box with the human at each
        pooled state x_h ~ N(mu_j, sigma_j) (horizontal plane) working on goal j."""
        gt = self.model.goal_table
        mu = gt.mu.astype(np.float32)
        J, P, n = len(mu), self.pool, len(goals)
        xh = np.repeat(mu[:, None, :], P, axis=1)
        xh[..., :2] += (rng.normal(0.0, 1.0, (J, P, 2))
                        * gt.sigma[:, None, None]).astype(np.float32)
        # a future task's operator is working at the goal (features.future_inputs)
        shape = (J, P, n, 3)
        X = future_inputs(self.model, x_start,
                          np.broadcast_to(xh[:, :, None, :], shape).reshape(-1, 3),
                          np.broadcast_to(goals[None, None, :, :], shape).reshape(-1, 3),
                          np.broadcast_to(mu[:, None, None, :], shape).reshape(-1, 3))
        return _score(self.model, self.model.predict(X)).reshape(J, P, n)

    def _horizon(self, ctx: DecisionContext) -> tuple[int, float]:
        """(depth, discount) of this decision's rollouts. With ``cycle`` in variant 2: to the
        end of the boxes' cycle (every place left before all are replaced), undiscounted.
        There every box is filled to its capacity in every cycle, so the sum of the boxes'
        unhindered place times is the same whatever the order, and what a choice changes is
        when each box is used relative to where the operator will be: a rollout to the end of
        the cycle compares first actions on exactly that (a shorter or discounted one credits
        a box that is merely near, and leaves the far ones for the end of the cycle, when
        there is no choice left)."""
        b = ctx.boxes
        if self.cycle and b.variant == 2:
            left = int(np.maximum(np.asarray(b.capacity) - np.asarray(b.fill), 0).sum()) - 1
            return max(left, 0), 1.0
        return self.max_depth, self.discount

    def _rollouts(self, rng: np.random.Generator, avail: list[int], ctx: DecisionContext,
                  table: np.ndarray, max_depth: int, discount: float) -> np.ndarray:
        """Sum over ``chunk`` rollouts of the discounted future reward, per first action."""
        A, R = len(avail), self.chunk
        J, P, n_act = table.shape
        future_ops = None
        if self.human == "operations":
            ops = self.model.operations
            # the operation in the middle of each future robot task (task d spans d..d+1 tasks)
            times = (np.arange(1, max_depth + 1) + 0.5) * ops.task_s
            future_ops = ops.sample_ops(rng, ctx.h_op, ctx.h_op_elapsed_s, times, R)
        boxes = ctx.boxes
        cap = boxes.capacity
        # fill state after the first action, per (first action, rollout)
        fill = np.broadcast_to(boxes.fill, (A, R, n_act)).copy()
        fill[np.arange(A), :, avail] += 1
        if boxes.variant == 1:
            fill[fill >= cap] = 0
        alive = np.ones((A, R), dtype=bool)
        total = np.zeros((A, R))
        gamma = 1.0
        ia = np.arange(A)[:, None]
        ir = np.arange(R)[None, :]
        for depth in range(max_depth):
            gamma *= discount
            open_ = fill < cap  # (A, R, n)
            alive &= open_.any(axis=2)
            if not alive.any():
                break
            # common random numbers: rollout r draws the same numbers under every first action
            if future_ops is None:
                j = rng.integers(0, J, (1, R))  # the paper: a goal drawn uniformly
            else:
                j = future_ops[None, :, depth]
            p = rng.integers(0, P, (1, R))
            if self.rollout == "random":
                keys = rng.random((1, R, n_act)) * open_ - (~open_)
            else:  # the best open box for the sampled human state (an informed rollout)
                keys = np.where(open_, table[j, p], -np.inf)
            act = keys.argmax(axis=2)
            total += gamma * table[j, p, act] * alive
            fill[ia, ir, act] += alive
            if boxes.variant == 1:
                fill[fill >= cap] = 0
        return total.sum(axis=1)


class ReferenceMonteCarlo:
    """A straightforward implementation of the paper's Alg. 2-4, for the benchmark only: one
    thread per action, one torch predict call per rollout step. Its inputs are the product's
    (``features.model_inputs`` at the root, ``features.future_inputs`` in the rollouts, for
    whatever feature set the model has) and so are its scores (a place-time model's: minus the
    predicted seconds); a worker thread's error is raised by :meth:`select`.

    Anytime within ``budget_s`` (the benchmark's way), or, with ``max_rollouts``, exactly that
    many rollouts per first action and no time limit (``budget_s=None``): a result that does
    not depend on how fast the machine is, for the tests."""

    name = "monte-carlo-reference"
    decide_at = "start_of_pick"

    def __init__(self, model, budget_s: float | None = 4.0, discount: float = 0.9,
                 max_depth: int = 4, seed: int = 0, max_rollouts: int | None = None) -> None:
        if budget_s is None and max_rollouts is None:
            raise ValueError("ReferenceMonteCarlo needs a time budget or a rollout count")
        if max_rollouts is not None and max_rollouts < 1:
            raise ValueError(f"max_rollouts must be at least 1, not {max_rollouts}")
        self.model = model
        self.budget_s = budget_s
        self.discount = discount
        self.max_depth = max_depth
        self.seed = seed
        self.max_rollouts = max_rollouts
        self.last_rollouts = 0

    def select(self, ctx: DecisionContext) -> Decision:
        avail = require_available(ctx)
        gt = self.model.goal_table
        x_h, g_h, _ = _observed_human(ctx, gt.mu)
        if x_h is None:
            x_h = g_h = gt.mu[0]
        goals = np.asarray(ctx.action_goals, dtype=np.float32)
        results: dict[int, tuple[float, int]] = {}
        errors: list[BaseException] = []
        deadline = math.inf if self.budget_s is None else time.perf_counter() + self.budget_s
        limit = math.inf if self.max_rollouts is None else self.max_rollouts
        model = self.model

        def reward(x: np.ndarray) -> float:
            return float(_score(model, model.predict_torch(x))[0])

        def evaluate(a: int, seed: int) -> None:
            rng = np.random.default_rng(seed)
            # the inputs the product feeds this model (features.model_inputs): any feature set
            x0, _ = model_inputs(model, ctx.x_r, x_h, goals[a], g_h, ctx.v_h,
                                 ctx.h_op_elapsed_s)
            r0 = reward(x0)
            boxes = ctx.boxes.copy()
            boxes.place(a)
            total, n = 0.0, 0
            while n < limit and time.perf_counter() < deadline:
                b = boxes.copy()
                ret, gamma = 0.0, 1.0
                for _ in range(self.max_depth):
                    av = b.available()
                    if not av:
                        break
                    act = int(rng.choice(av))
                    j = int(rng.integers(len(gt.mu)))
                    xh = gt.mu[j].copy()
                    xh[:2] += rng.normal(0.0, gt.sigma[j], 2)
                    gamma *= self.discount
                    ret += gamma * reward(future_inputs(model, ctx.pick_m, xh, goals[act],
                                                        gt.mu[j]))
                    b.place(act)
                total += ret
                n += 1
            results[a] = (r0 + total / max(n, 1), n)

        def run(a: int, seed: int) -> None:
            try:
                evaluate(a, seed)
            except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
                errors.append(e)

        threads = [threading.Thread(target=run, args=(a, self.seed + i))
                   for i, a in enumerate(avail)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:  # a worker's failure is the decision's, not a silent NaN score
            raise errors[0]
        self.last_rollouts = sum(n for _, n in results.values())
        scores = np.full(len(goals), np.nan)
        for a, (v, _) in results.items():
            scores[a] = v
        return Decision(int(np.nanargmax(scores)), scores, {"rollouts": self.last_rollouts})
