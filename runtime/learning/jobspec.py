"""The retraining job's specification (``JOB_DIR/job.json``): what
runtime/learning/retrain.py's process trains and validates, and what
runtime/learning/validation.py reads of it. A module of its own so that the process and the
validation share it without importing each other."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from drivers.durable import replace_file
from runtime.learning.selection import RetrainError

JOB = "job.json"
REASONS = ("drift", "schedule", "operator")
OLDER_GOALS = ("own", "recent")
TRAIN_INIT = ("parent", "scratch")


@dataclass
class JobSpec:
    id: str  # the candidate's model id in the registry
    registry: str
    scenario: str  # a packaged scenario's name or a TOML path
    parent: str  # the running model's id
    reason: str  # drift, schedule or operator
    live: str  # the live dataset directory
    older: list[str] = field(default_factory=list)
    recent_min: float = 30.0
    holdout_min: float = 3.0
    older_share: float = 0.5
    block_min: float = 5.0
    margin: float = 0.1
    min_z: float = 1.0
    min_recent_min: float = 2.0
    # after a drift alarm: the older share when the cell is the same cell (same_cell below),
    # None: always ``older_share``
    older_share_same_cell: float | None = None
    same_safety_tol: float = 0.05
    same_areas_m: float = 0.5
    # the human goals of the older samples: "own", each older block's own (each operation's
    # mean position in that block), or "recent", the recent data's for every sample
    older_goals: str = "recent"
    # also score the running model's network with the recent goal table (no training: what
    # the operator's areas moving asks for) and take it as the candidate when it validates
    # better than the trained one
    parent_network: bool = False
    # the trained candidate starts from "scratch" (random weights) or from the "parent"'s
    # network (fine-tuned on the selected data; a parent of several networks: from scratch)
    train_init: str = "scratch"
    # False: no training, the candidate is the running network with the recent goal table
    # (the first candidate after the areas check's alarm: runtime/learning/learner.py)
    train: bool = True
    seed: int = 0
    trigger_t_s: float | None = None  # cell time of the trigger (documentation)
    by: str = "cell"

    def write(self, job_dir: Path) -> Path:
        job_dir.mkdir(parents=True, exist_ok=True)
        p = job_dir / JOB
        _write_json(p, asdict(self))
        return p

    @classmethod
    def read(cls, job_dir: Path) -> JobSpec:
        p = Path(job_dir) / JOB
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RetrainError(f"{p}: (file): unreadable job: {e}") from None
        try:
            spec = cls(**d)
        except TypeError as e:
            raise RetrainError(f"{p}: {e}") from None
        if spec.train_init not in TRAIN_INIT:
            raise RetrainError(f"{p}: train_init: expected one of {', '.join(TRAIN_INIT)}, "
                               f"got {spec.train_init!r}")
        if spec.older_goals not in OLDER_GOALS:
            raise RetrainError(f"{p}: older_goals: expected one of {', '.join(OLDER_GOALS)}, "
                               f"got {spec.older_goals!r}")
        if spec.reason not in REASONS:
            raise RetrainError(f"{p}: reason: expected one of {', '.join(REASONS)}, got "
                               f"{spec.reason!r}")
        return spec


def _write_json(path: Path, obj: dict) -> None:
    replace_file(path, json.dumps(obj, indent=2) + "\n")  # whole, fsynced, renamed
