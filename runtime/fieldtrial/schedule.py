"""The arm of each task of a field trial: permuted blocks, seeded.

Tasks are numbered by *slot* (the trial's counted tasks: a task that is not counted, because a
pause or a fault interrupted it, gives its slot to the next task). Slots come in blocks of
``block`` (even); each block holds ``block // 2`` tasks of each arm in a random order drawn
from ``(seed, block index)`` alone, so the schedule is balanced after every block, the same
after a restart (nothing to store) and the same in a replay.

Why blocks of 2 by default (measured on the simulated busy paper-real, greedy against
reactive, bench/field_trial.py ``carryover``): the task after a greedy task is no faster or
slower, beyond its standard error, than the task after a reactive one, so one task's choice
does not measurably carry over into the next and the shortest balanced block is the best
one: the pair's two tasks are 20-40 s apart, so a change of operator or pace hits both arms
alike, and the pair's difference is the test's observation (sequential.py).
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
