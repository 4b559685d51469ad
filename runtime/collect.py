"""Collecting training data on the simulated cell, with every decision recorded.

:func:`collect` runs a collect policy (random, the paper's way; or a heuristic such as reactive
with a bounded exploration share, so that commissioning costs little production) on the
simulated cell until the asked minutes of cell time are recorded. Besides the 10 Hz samples it
writes, for each task, a ``decision`` event (the state the decision was taken in, the available
boxes, the chosen one and the probability of every available box under the collecting policy,
exploration included) and a ``task_end`` event (the pick and place durations): the log that
:mod:`runtime.ope` estimates other policies from, without a simulator. The records are those of
the cell controller's collect mode (runtime/controller/activities.py), built by the same
functions (:func:`decision_record`).

The exploration share is :class:`runtime.scheduling.explore.Exploration`: with probability
``explore`` the policy's box is replaced by another available box drawn uniformly, and of any
50 consecutive decisions at most ``explore_max_fraction`` are explored (default twice the share,
capped at 1, so that the bound rarely takes the exploration away). The probability recorded is
the one in force at that decision: 0 exploration where the window is full.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from runtime.scheduling.base import Decision, DecisionContext

#: the policies :func:`collect` runs without a model
COLLECT_POLICIES = ("random", "round-robin", "reactive", "nearest-reactive")


def _r(v: Any, nd: int = 4) -> Any:
    if v is None:
        return None
    return [round(float(x), nd) for x in np.asarray(v, dtype=float).ravel()]


def context_record(ctx: DecisionContext) -> dict:
    """The state a decision was taken in, as JSON: everything of the
    :class:`~runtime.scheduling.base.DecisionContext` that is not the cell's layout (the boxes'
    goals and the pick point come from the cell file; the boxes' capacity is recorded so that
    the available set is reproducible from the record alone)."""
    return {"x_r": _r(ctx.x_r), "x_h": _r(ctx.x_h), "h_op": ctx.h_op,
            "h_op_elapsed_s": None if ctx.h_op_elapsed_s is None
            else round(float(ctx.h_op_elapsed_s), 3),
            "v_h": _r(ctx.v_h), "fill": [int(v) for v in ctx.boxes.fill],
            "capacity": [int(v) for v in ctx.boxes.capacity]}


def decision_record(ctx: DecisionContext, decision: Decision, probabilities: list[float],
                    policy: str, explore: float) -> dict:
    """The fields of a ``decision`` event (besides run, task and t_s): the available boxes, the
    chosen one, the probability of each available box (aligned with ``available``) under the
    collecting policy with its exploration, the policy's name, ``explore_epsilon`` the
    exploration probability in force at this decision, the state; and the decision's notes
    (``explore``: "epsilon" or "drift" where it was explored, ``policy_box`` the policy's own
    choice then, ``fallback``; see runtime/scheduling/explore.py)."""
    return {"available": [int(a) for a in ctx.available], "box": int(decision.action),
            "probabilities": [round(float(p), 6) for p in probabilities], "policy": policy,
            "explore_epsilon": round(float(explore), 6), "state": context_record(ctx),
            **{k: v for k, v in decision.info.items() if isinstance(v, str | int | float)}}


def collect(cfg, minutes: float, out: str | Path, seed: int = 0, progress: bool = True,
            policy: str = "random", explore: float = 0.0, model=None,
            explore_max_fraction: float | None = None) -> int:
    """Runs of ``policy`` on the simulated cell until ``minutes`` of cell time are recorded
    (the last run stops at the first task boundary past that). Returns the samples written.

    ``policy``: a name :func:`runtime.scheduling.make_policy` knows; one of
    :data:`COLLECT_POLICIES`, or a learned one with ``model`` (a loaded model). ``explore`` in
    [0, 1]: the exploration share (module doc), ``explore_max_fraction`` its window bound."""
    from runtime.config import cell_origin
    from runtime.dataset import DatasetWriter
    from runtime.episode import EpisodeRunner
    from runtime.scheduling import make_policy
    from runtime.scheduling.explore import Exploration

    if not 0.0 <= explore <= 1.0:
        raise ValueError(f"explore must be in [0, 1], not {explore}")
    if policy == "oracle":
        raise ValueError("the oracle cannot collect (it needs the future of the simulated "
                         "world); choose " + ", ".join(COLLECT_POLICIES))
    if policy not in COLLECT_POLICIES and model is None:
        raise ValueError(f"collect policy {policy!r} needs a model; without one choose "
                         + ", ".join(COLLECT_POLICIES))
    bound = min(1.0, 2.0 * explore) if explore_max_fraction is None else explore_max_fraction
    exploration = Exploration(explore, bound, seed=seed) if explore > 0 else None
    target = int(minutes * 60 / 0.1)
    w = DatasetWriter(out, cfg.name, cfg.dt_s, [a.button for a in cfg.human.areas],
                      [b.name for b in cfg.robot.boxes], cell=cell_origin(cfg))
    bar = None
    if progress:
        from runtime.progress import progress_bar

        bar = progress_bar(target, f"collect {cfg.name}", "sample")
    try:
        while w.rows < target:
            run = w.new_run()
            run_seed = seed * 100_000 + run
            w.event(0.0, "run_start", scenario=cfg.name, seed=run_seed, variant=cfg.variant,
                    policy=policy, explore_epsilon=explore,
                    explore_max_fraction=bound if exploration is not None else None)
            before = w.rows

            def on_decision(task: int, ctx: DecisionContext, d: Decision, probs: list[float],
                            eps: float) -> None:
                w.event(ctx.t_s, "decision", task=task,
                        **decision_record(ctx, d, probs, policy, eps))

            def on_task_end(rec) -> None:
                w.event(rec.end_s, "task_end", task=rec.task, box=rec.box,
                        pick_s=round(rec.pick_s, 3),
                        place_s=round(rec.exec_time_s - rec.pick_s, 3),
                        exec_time_s=round(rec.exec_time_s, 3))

            er = EpisodeRunner(cfg, seed=run_seed,
                               policy_factory=lambda e, s=run_seed: make_policy(
                                   policy, cfg, model=model, seed=s),
                               sink=w.sample, explore=exploration, on_decision=on_decision,
                               on_task_end=on_task_end)
            er.run(cfg.tasks_per_run, stop=lambda: w.rows >= target)
            if bar is not None:
                bar.update(w.rows - before)
    finally:
        w.close()
        if bar is not None:
            bar.close()
    return w.rows
