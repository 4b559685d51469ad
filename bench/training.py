"""Training time for 54,000 samples (90 min of cell time at 10 Hz, as in the paper).

    .venv/bin/python bench/training.py
Last line of stdout: {"train_s": ..., "samples": ..., "epochs": ..., "test_mse": ..., "k": ...}
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.commands import collect  # noqa: E402
from runtime.config import load_scenario  # noqa: E402
from runtime.dataset import load_dataset  # noqa: E402
from runtime.learning.train import train_model  # noqa: E402


def main() -> None:
    cfg = load_scenario("paper-real")
    with tempfile.TemporaryDirectory() as d:
        collect(cfg, 90.0, Path(d) / "data", seed=11, progress=False)
        ds = load_dataset(Path(d) / "data")
        t0 = time.perf_counter()
        res = train_model(ds, horizon_s=14.0, hidden_layers=cfg.learning.hidden_layers)
        wall = time.perf_counter() - t0
    print(json.dumps({"train_s": round(wall, 2), "samples": len(ds), "epochs": res.epochs,
                      "test_mse": round(res.test_mse, 6), "k": res.k}))


if __name__ == "__main__":
    main()
