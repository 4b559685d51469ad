"""The arm of each task of a field trial: permuted blocks, seeded.

Tasks are numbered by *slot* (the trial's counted tasks: a task that is not counted, because a
pause or a fault interrupted it, gives its slot to the next task). Slots come in blocks of
``block`` (even); each block holds ``block // 2`` tasks of each arm in a random order drawn
from ``(seed, block index)`` alone, so the schedule is balanced after every block, the same
after a restart (nothing to store) and the same in a replay.

Why blocks of 2 by default, and what carries over (measured on the simulated busy paper-real,
greedy against reactive, 8 runs of 200 tasks whose arm was drawn task by task,
bench/field_trial.py ``carryover``): a greedy task after a reactive one takes 0.15 s
(standard error 0.20 s) longer than after a greedy one, nothing; but a reactive task after a
greedy one is 0.89 s (s.e. 0.35 s) *faster* than after a reactive one: greedy leaves the cell
in a better state for the next task. The lag-1 correlation of exec times is small either way
(0.05 in runs of one policy, 0.04 interleaved). So interleaving measures the arms' difference
as it is when they alternate, and with a carry-over like this one it is smaller than between
separate runs: greedy's gain over reactive measured 3.98 s per task (median over 100 trials)
against 4.9 s between separate evaluation runs. That costs tasks to a verdict, never the
winner's sign here; with an arm whose effect on the next task is larger than its own margin, a
trial on blocks of 2 can call two policies equivalent that differ in separate runs. Blocks
of 2 are kept as the default because they are the shortest balanced ones: a change of
operator or pace within the 20-40 s of a pair hits both arms alike, and the pair's
difference is the test's observation (sequential.py). ``block`` (the station's
``[trial] block``) sets longer permuted blocks.
"""

from __future__ import annotations

import numpy as np

ARMS = ("A", "B")
_STREAM = 0x7F1E1D  # keeps the schedule's draws apart from the session's other uses of seed


class ScheduleError(ValueError):
    pass


class BlockSchedule:
    """``arm(slot)`` -> "A" or "B"; ``block``: the block length (an even number >= 2)."""

    def __init__(self, seed: int, block: int = 2) -> None:
        if block < 2 or block % 2:
            raise ScheduleError(f"the block length must be an even number >= 2, got {block}")
        self.seed = int(seed)
        self.block = int(block)

    def block_order(self, b: int) -> tuple[str, ...]:
        rng = np.random.default_rng([_STREAM, self.seed & 0xFFFFFFFF, int(b)])
        half = self.block // 2
        order = rng.permutation(np.array([0] * half + [1] * half))
        return tuple(ARMS[int(i)] for i in order)

    def arm(self, slot: int) -> str:
        if slot < 0:
            raise ScheduleError(f"slot must be >= 0, got {slot}")
        return self.block_order(slot // self.block)[slot % self.block]

    def arms(self, n: int) -> list[str]:
        return [self.arm(k) for k in range(n)]
