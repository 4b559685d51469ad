"""Simulator speed: virtual seconds per wall second on the paper-real cell with the random
policy (the whole task loop through the driver interfaces, not just the world step).

    .venv/bin/python bench/sim.py [--runs 10] [--tasks 40] [--smoke]
Last line of stdout: {"realtime_factor": ..., "ticks_per_s": ..., "virtual_s": ...}
``--smoke``: 2 runs of 5 tasks (tests/bench: the code path, not the figures).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.episode import EpisodeRunner  # noqa: E402
from runtime.scheduling import make_policy  # noqa: E402

SMOKE_KEYS = ("realtime_factor", "ticks_per_s", "virtual_s", "wall_s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("--smoke", action="store_true", help="2 runs of 5 tasks")
    a = ap.parse_args()
    if a.smoke:
        a.runs, a.tasks = 2, 5
    cfg = load_scenario("paper-real")
    virtual = ticks = 0
    t0 = time.perf_counter()
    for r in range(a.runs):
        er = EpisodeRunner(cfg, seed=r, policy_factory=lambda e, r=r: make_policy("random", cfg,
                                                                                   seed=r))
        er.run(a.tasks)
        virtual += er.cell.t_s
        ticks += er.cell.tick
    wall = time.perf_counter() - t0
    print(json.dumps({"realtime_factor": round(virtual / wall, 1),
                      "ticks_per_s": round(ticks / wall), "virtual_s": round(virtual, 1),
                      "wall_s": round(wall, 3)}))


if __name__ == "__main__":
    main()
