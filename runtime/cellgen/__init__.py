"""Generated cells: random but plausible cells, for measuring the method on cells nobody tuned
it for (issue 26).

A seed gives one cell, the same one every time (byte for byte the same TOML):

- ``generate_cell_toml(seed)``: the cell as a commented TOML document (each drawn quantity says
  what was drawn and from which range), what ``hrc-cell scenarios generate --seed N`` writes;
- ``generated_config(seed)``: that document through the loader of every cell file
  (:func:`runtime.config.load_scenario` of ``"gen:<seed>"``, which every ``--scenario`` option
  accepts). Its name is ``gen-<seed>``, its source ``gen:<seed>``; a dataset recorded on it
  records ``{"path": "gen:<seed>", "sha256": ...}`` as its cell's origin, and finds the cell
  again by drawing it anew (:func:`runtime.dataset.dataset_cell`; the dataset's copy if the
  generator has changed since).

What a cell holds: a UR5e with 3-6 boxes at reachable poses and a pick point in front of it;
an operator among 2-5 areas (beside a box, beside the robot's path from the pick point to a
box, or outside the workspace) with operations from a few seconds to a minute and habits from
a fixed cycle to uniform; the simulated safety function a staircase (3d or planar distance) or
speed-and-separation with the operator's speed. Variant 1, 40 tasks per run, no ``[learning]``
table (the product chooses its own model settings on such a cell). The ranges are the
constants of :mod:`runtime.cellgen.draw`.

The seeds are split:

- ``TUNING_SEEDS`` = range(1, 1000): development. Anyone may look at these cells and choose
  settings (model settings, criteria, thresholds, defaults) on them.
- ``HELDOUT_SEEDS`` = range(10000, 11000): report only. Nothing is chosen on them: run them to
  report a figure (``bench/generalization.py``'s default), never to pick a setting, and do
  not look at one to decide what to change.
"""

from __future__ import annotations

import tomllib

from runtime.cellgen.draw import (
    GENERATED_PREFIX,
    cell_toml,
    draw_cell,
    generated_seed,
    scenario_of_cell_name,
)
from runtime.config import CellConfig, parse_config

__all__ = ["GENERATED_PREFIX", "HELDOUT_SEEDS", "TUNING_SEEDS", "draw_cell",
           "generate_cell_toml", "generated_config", "generated_seed", "scenario_name",
           "scenario_of_cell_name"]

TUNING_SEEDS = range(1, 1000)
HELDOUT_SEEDS = range(10000, 11000)


def generate_cell_toml(seed: int) -> str:
    """The cell of ``seed`` as commented TOML text (the same text for the same seed)."""
    return cell_toml(draw_cell(seed))


def scenario_name(seed: int) -> str:
    """What ``--scenario`` takes for the cell of ``seed``: ``gen:<seed>``."""
    return f"{GENERATED_PREFIX}{int(seed)}"


def generated_config(seed: int) -> CellConfig:
    """The cell of ``seed``, parsed and validated by :mod:`runtime.config` like any cell file
    (what ``load_scenario("gen:<seed>")`` returns), its source ``gen:<seed>``."""
    return parse_config(tomllib.loads(generate_cell_toml(seed)), scenario_name(seed))
