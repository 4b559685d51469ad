"""Simulator speed: virtual seconds per wall second on the paper-real cell with the random
policy (the whole task loop through the driver interfaces, not just the world step).

    .venv/bin/python bench/sim.py
Last line of stdout: {"realtime_factor": ..., "ticks_per_s": ..., "virtual_s": ...}
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.episode import EpisodeRunner  # noqa: E402
from runtime.scheduling import make_policy  # noqa: E402


def main() -> None:
    cfg = load_scenario("paper-real")
    virtual = ticks = 0
    t0 = time.perf_counter()
    for r in range(10):
        er = EpisodeRunner(cfg, seed=r, policy_factory=lambda e, r=r: make_policy("random", cfg,
                                                                                   seed=r))
        er.run(40)
        virtual += er.cell.t_s
        ticks += er.cell.tick
    wall = time.perf_counter() - t0
    print(json.dumps({"realtime_factor": round(virtual / wall, 1),
                      "ticks_per_s": round(ticks / wall), "virtual_s": round(virtual, 1),
                      "wall_s": round(wall, 3)}))


if __name__ == "__main__":
    main()
