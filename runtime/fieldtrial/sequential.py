"""The sequential test of a field trial: is arm A's mean execution time per task shorter than
arm B's, by at least the station's minimum margin, or are they equivalent within it? It may be
looked at after every task without inflating its error.

The observation is one *block* of the schedule (schedule.py: ``block // 2`` tasks of each arm
in a random order): ``d = mean(A's times in the block) - mean(B's)``, in seconds (negative: A
faster). Blocks are close in time, so a slow change of operator or pace cancels within one.
Over the blocks, the test keeps an always-valid confidence sequence for ``mu = E[d]``: the
asymptotic confidence sequence of Waudby-Smith, Arbour, Sinha, Kennedy and Ramdas,
"Time-uniform central limit theory and asymptotic confidence sequences" (2021,
arXiv:2103.06476, Theorem 2.2), i.e. Robbins' two-sided normal-mixture boundary (the one
behind the mSPRT of Johari, Pekelis and Walsh, "Always valid inference", 2017) with the sample
variance plugged in::

    mu_hat_n +- sd_n * sqrt(2 (n rho^2 + 1) / (n^2 rho^2) * log(sqrt(n rho^2 + 1) / alpha))

which covers ``mu`` at every ``n`` simultaneously with probability >= 1 - alpha
(asymptotically), so stopping at the first ``n`` where it says something keeps the error at
alpha. ``rho`` tunes where it is tightest: ``rho^2 = (-2 log alpha + log(1 - 2 log alpha)) /
n_star`` (the same paper, eq. 3.3) with ``n_star`` blocks. As an asymptotic result it needs a
few blocks before its variance estimate means anything: no verdict before ``min_blocks``.

Verdicts, with margin delta > 0 and the interval [lo, hi] after n blocks:

- ``A``: hi <= -delta (A faster by at least the margin), ``B``: lo >= delta;
- ``equivalent``: -delta < lo and hi < delta (the interval lies inside the margin);
- ``undecided``: none of these when ``max_tasks`` tasks are counted.

Equal arms give a wrong winner only when the sequence misses ``mu = 0`` by the margin, with
probability below alpha; tests/fieldtrial/test_sequential.py measures it on made-up arms and
bench/field_trial.py on A/A trials of the simulated cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

VERDICTS = ("A", "B", "equivalent", "undecided")


class TrialError(ValueError):
    pass


def rho_for(alpha: float, n_star: float) -> float:
    """The mixture's width that makes the boundary tightest near ``n_star`` observations."""
    la = -2.0 * math.log(alpha)
    return math.sqrt((la + math.log(1.0 + la)) / n_star)


def cs_radius(n: int, sd: float, alpha: float, rho: float) -> float:
    """Half-width of the two-sided normal-mixture confidence sequence after ``n`` observations
    of standard deviation ``sd`` (Waudby-Smith et al. 2021, Theorem 2.2)."""
    if n <= 0:
        return math.inf
    r2 = n * rho * rho
    return sd * math.sqrt(2.0 * (r2 + 1.0) / (n * r2) * math.log(math.sqrt(r2 + 1.0) / alpha))


@dataclass
class TrialConfig:
    margin_s: float = 1.0
    alpha: float = 0.05
    max_tasks: int = 400
    block: int = 2
    min_blocks: int = 10
    n_star: float = 50.0

    def check(self) -> None:
        if not self.margin_s > 0:
            raise TrialError(f"margin_s must be > 0, got {self.margin_s}")
        if not 0 < self.alpha < 1:
            raise TrialError(f"alpha must be in (0, 1), got {self.alpha}")
        if self.block < 2 or self.block % 2:
            raise TrialError(f"block must be an even number >= 2, got {self.block}")
        if self.max_tasks < self.block:
            raise TrialError(f"max_tasks ({self.max_tasks}) must be at least one block "
                             f"({self.block})")
        if self.min_blocks < 2:
            raise TrialError(f"min_blocks must be >= 2, got {self.min_blocks}")


@dataclass
class SequentialTest:
    """Feed it every counted task in the schedule's order (:meth:`observe`); after each, its
    :meth:`state` says the estimate, the interval and the verdict (None while running)."""

    cfg: TrialConfig = field(default_factory=TrialConfig)
    tasks: int = 0
    n: int = 0  # complete blocks
    mean: float = 0.0
    m2: float = 0.0
    verdict: str | None = None
    stopped_at_task: int | None = None
    _block: dict = field(default_factory=lambda: {"A": [], "B": []})
    _count: dict = field(default_factory=lambda: {"A": 0, "B": 0})
    _sum: dict = field(default_factory=lambda: {"A": 0.0, "B": 0.0})
    # per task (arm, time) and per block its difference: what the report draws
    history: list[tuple[str, float]] = field(default_factory=list)
    path: list[tuple[int, float, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.cfg.check()
        self.rho = rho_for(self.cfg.alpha, self.cfg.n_star)

    @property
    def done(self) -> bool:
        return self.verdict is not None

    @property
    def sd(self) -> float:
        return math.sqrt(self.m2 / (self.n - 1)) if self.n >= 2 else math.nan

    def interval(self) -> tuple[float, float]:
        if self.n < 2:
            return -math.inf, math.inf
        r = cs_radius(self.n, self.sd, self.cfg.alpha, self.rho)
        return self.mean - r, self.mean + r

    def observe(self, arm: str, exec_time_s: float) -> str | None:
        """One counted task of ``arm`` ("A"/"B"); returns the verdict when this task ends the
        trial, else None."""
        if self.done:
            raise TrialError(f"the trial has ended ({self.verdict}); no more tasks")
        if arm not in ("A", "B"):
            raise TrialError(f"arm must be 'A' or 'B', got {arm!r}")
        if not math.isfinite(exec_time_s) or exec_time_s < 0:
            raise TrialError(f"exec_time_s must be a finite time >= 0, got {exec_time_s}")
        half = self.cfg.block // 2
        if len(self._block[arm]) >= half:
            raise TrialError(f"task {self.tasks}: the block already holds {half} tasks of arm "
                             f"{arm} (tasks must follow the schedule)")
        self.tasks += 1
        self.history.append((arm, float(exec_time_s)))
        self._count[arm] += 1
        self._sum[arm] += float(exec_time_s)
        self._block[arm].append(float(exec_time_s))
        if len(self._block["A"]) == half and len(self._block["B"]) == half:
            d = (sum(self._block["A"]) - sum(self._block["B"])) / half
            self._block = {"A": [], "B": []}
            self.n += 1
            delta = d - self.mean
            self.mean += delta / self.n
            self.m2 += delta * (d - self.mean)
            lo, hi = self.interval()
            self.path.append((self.tasks, self.mean, lo, hi))
            if self.n >= self.cfg.min_blocks:
                m = self.cfg.margin_s
                if hi <= -m:
                    self.verdict = "A"
                elif lo >= m:
                    self.verdict = "B"
                elif -m < lo and hi < m:
                    self.verdict = "equivalent"
        if self.verdict is None and self.tasks >= self.cfg.max_tasks:
            self.verdict = "undecided"
        if self.verdict is not None:
            self.stopped_at_task = self.tasks
        return self.verdict

    def state(self) -> dict:
        """JSON-ready: tasks counted, blocks, the estimate of mean(A) - mean(B) in seconds and
        its interval (None before two blocks), the verdict."""
        lo, hi = self.interval()
        fin = math.isfinite(lo)
        counts = self._count
        means = {a: round(self._sum[a] / counts[a], 3) if counts[a] else None
                 for a in ("A", "B")}
        return {"tasks": self.tasks, "blocks": self.n, "tasks_a": counts["A"],
                "tasks_b": counts["B"], "mean_a_s": means["A"], "mean_b_s": means["B"],
                "diff_s": round(self.mean, 4) if self.n else None,
                "lo_s": round(lo, 4) if fin else None, "hi_s": round(hi, 4) if fin else None,
                "margin_s": self.cfg.margin_s, "alpha": self.cfg.alpha,
                "max_tasks": self.cfg.max_tasks, "verdict": self.verdict}
