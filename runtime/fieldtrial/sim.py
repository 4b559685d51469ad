"""Simulated field trials, through the same schedule and sequential test as the live cell: the
simulated cell's episode loop (runtime/episode.py) with a policy that runs each task's arm
(:class:`ArmSwitch`), the test fed after every task and the trial stopped at its verdict.
bench/field_trial.py runs many of them for the error rates; :func:`carryover` measures
whether one task's choice carries over into the next (the choice of the block length)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from runtime.episode import EpisodeRunner
from runtime.fieldtrial.schedule import BlockSchedule
from runtime.fieldtrial.sequential import SequentialTest, TrialConfig
from runtime.scheduling.base import Decision, DecisionContext, Policy


class ArmSwitch:
    """A policy that asks ``policies[arm]`` (``arm`` set before each task)."""

    def __init__(self, policies: dict[str, Policy]) -> None:
        self.policies = policies
        kinds = {getattr(p, "decide_at", "end_of_pick") for p in policies.values()}
        if len(kinds) != 1:
            raise ValueError("the arms decide at different points of the task "
                             f"({', '.join(sorted(kinds))}): not supported in simulation")
        self.decide_at = kinds.pop()
        self.arm = "A"
        self.name = "+".join(getattr(p, "name", "?") for p in policies.values())

    def select(self, ctx: DecisionContext) -> Decision:
        return self.policies[self.arm].select(ctx)


#: (cfg, runner, arm "A"/"B", seed) -> the arm's policy
PolicyMaker = Callable[..., Policy]


@dataclass
class SimTrialResult:
    seed: int
    verdict: str
    tasks: int
    diff_s: float | None
    lo_s: float | None
    hi_s: float | None
    times: list[tuple[str, float]]


def run_trial(cfg, make: PolicyMaker, seed: int, trial: TrialConfig) -> SimTrialResult:
    """One simulated trial on the cell ``cfg`` with operator seed ``seed``: the schedule of
    ``seed``, the test of ``trial``, until its verdict."""
    sched = BlockSchedule(seed, trial.block)
    test = SequentialTest(trial)
    holder: dict = {}

    def factory(er: EpisodeRunner) -> Policy:
        sw = ArmSwitch({a: make(cfg, er, a, seed) for a in ("A", "B")})
        sw.arm = sched.arm(0)
        holder["sw"] = sw
        return sw

    last: list = []

    def after_task() -> bool:
        test.observe(sw.arm, last[-1].exec_time_s)
        if test.done:
            return True
        sw.arm = sched.arm(test.tasks)
        return False

    er = _runner(cfg, seed, factory, last.append)
    sw = holder["sw"]
    er.run(trial.max_tasks + 1, stop=after_task)
    st = test.state()
    return SimTrialResult(seed, str(test.verdict), test.tasks, st["diff_s"], st["lo_s"],
                          st["hi_s"], list(test.history))


def _runner(cfg, seed: int, factory, on_task_end) -> EpisodeRunner:
    """An episode runner that hands each finished task record to ``on_task_end`` before its
    ``stop()`` is asked."""
    return EpisodeRunner(cfg, seed=seed, policy_factory=factory, on_task_end=on_task_end)


def carryover(cfg, make: PolicyMaker, seeds: list[int], tasks: int) -> dict:
    """Does one task's arm carry over into the next task's time? On runs whose arms are drawn
    at random task by task (independently, p = 1/2), the mean time of a task of arm X after a
    task of the other arm minus after a task of X, per arm, with its standard error; and the
    lag-1 correlation of exec times in runs of one arm and in such alternating runs."""
    rows = []  # (arm, previous arm, time)
    lag1 = {"pure": [], "mixed": []}
    for seed in seeds:
        rng = np.random.default_rng([0xC0, seed])
        arms = ["A" if b else "B" for b in rng.integers(0, 2, tasks)]
        times = _times(cfg, make, seed, arms)
        rows += [(arms[k], arms[k - 1], times[k]) for k in range(1, len(times))]
        lag1["mixed"].append(_lag1(times))
        for a in ("A", "B"):
            lag1["pure"].append(_lag1(_times(cfg, make, seed, [a] * tasks)))
    out: dict = {"runs": len(seeds), "tasks_per_run": tasks}
    for a in ("A", "B"):
        same = np.array([t for x, p, t in rows if x == a and p == a])
        other = np.array([t for x, p, t in rows if x == a and p != a])
        ok = len(same) >= 2 and len(other) >= 2
        d = float(other.mean() - same.mean()) if ok else None
        se = (float(np.sqrt(other.var(ddof=1) / len(other) + same.var(ddof=1) / len(same)))
              if ok else None)
        out[f"after_other_minus_after_same_{a}_s"] = None if d is None else round(d, 3)
        out[f"after_other_minus_after_same_{a}_se_s"] = None if se is None else round(se, 3)
    for k in ("pure", "mixed"):
        v = [x for x in lag1[k] if np.isfinite(x)]
        out[f"lag1_corr_{k}"] = round(float(np.mean(v)), 3) if v else None
    return out


def _times(cfg, make: PolicyMaker, seed: int, arms: list[str]) -> list[float]:
    holder: dict = {}

    def factory(er: EpisodeRunner) -> Policy:
        sw = ArmSwitch({a: make(cfg, er, a, seed) for a in ("A", "B")})
        sw.arm = arms[0]
        holder["sw"] = sw
        return sw

    er = EpisodeRunner(cfg, seed=seed, policy_factory=factory)
    k = [0]

    def nxt() -> bool:
        k[0] += 1
        if k[0] < len(arms):
            holder["sw"].arm = arms[k[0]]
        return False

    res = er.run(len(arms), stop=nxt)
    return [t.exec_time_s for t in res.tasks]


def _lag1(x: list[float]) -> float:
    a = np.asarray(x, dtype=float)
    if a.size < 3 or a.std() == 0:
        return float("nan")
    return float(np.corrcoef(a[:-1], a[1:])[0, 1])
