"""The station's ``[trial]`` table: how `hrc-cell run --trial A,B` decides::

    [trial]
    margin_s = 1.0      # the minimum difference of mean exec time per task that counts (s)
    alpha = 0.05        # the test's error: a wrong winner at most this often (sequential.py)
    max_tasks = 200     # counted tasks at most; then "undecided"
    prefer = "second"   # who runs on a tie (equivalent or undecided): "first", "second" or
                        #   one of the two policies' names
    block = 2           # tasks per block of the schedule (even; schedule.py)
    min_blocks = 10     # no verdict before this many blocks

Validated like the rest of the station file (runtime/controller/settings.py): errors name the
file and ``trial.<key>``.
"""

from __future__ import annotations

from dataclasses import dataclass

from runtime.fieldtrial.sequential import TrialConfig


@dataclass(frozen=True)
class TrialSettings:
    margin_s: float = 1.0
    alpha: float = 0.05
    max_tasks: int = 200
    prefer: str = "second"
    block: int = 2
    min_blocks: int = 10

    def config(self) -> TrialConfig:
        return TrialConfig(margin_s=self.margin_s, alpha=self.alpha, max_tasks=self.max_tasks,
                           block=self.block, min_blocks=self.min_blocks)

    def as_dict(self) -> dict:
        return {"margin_s": self.margin_s, "alpha": self.alpha, "max_tasks": self.max_tasks,
                "prefer": self.prefer, "block": self.block, "min_blocks": self.min_blocks}


KEYS = ("margin_s", "alpha", "max_tasks", "prefer", "block", "min_blocks")


def parse_trial(r) -> TrialSettings:
    """``r``: the station file's ``[trial]`` table (a ``runtime.config._Reader``)."""
    r.unknown_keys(set(KEYS))
    d = TrialSettings()
    block = r.int("block", default=d.block, min=2)
    if block % 2:
        raise r.fail("block", f"expected an even number of tasks (half of each arm), got {block}")
    max_tasks = r.int("max_tasks", default=d.max_tasks, min=2)
    if max_tasks < block:
        raise r.fail("max_tasks", f"expected at least one block ({block} tasks), got {max_tasks}")
    return TrialSettings(
        margin_s=r.float("margin_s", default=d.margin_s, min=0.0, strict_min=True),
        alpha=r.float("alpha", default=d.alpha, min=0.0, max=0.5, strict_min=True),
        max_tasks=max_tasks,
        prefer=r.str("prefer", default=d.prefer),
        block=block,
        min_blocks=r.int("min_blocks", default=d.min_blocks, min=2),
    )
