"""Training time for 54,000 samples (90 min of cell time at 10 Hz, as in the paper).

    .venv/bin/python bench/training.py [--minutes 90] [--max-epochs N] [--smoke]
Last line of stdout: {"train_s": ..., "samples": ..., "epochs": ..., "test_mse": ..., "k": ...}
``--smoke``: 5 min of data, at most 3 epochs (tests/bench: the code path, not the figures).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import load_scenario  # noqa: E402
from runtime.dataset import load_dataset  # noqa: E402
from runtime.jobs import ensure_dataset  # noqa: E402
from runtime.learning.train import train_model  # noqa: E402

SMOKE_KEYS = ("train_s", "samples", "epochs", "test_mse", "k")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=90.0)
    ap.add_argument("--max-epochs", type=int, default=200)
    ap.add_argument("--smoke", action="store_true", help="5 min of data, 3 epochs")
    a = ap.parse_args()
    if a.smoke:
        a.minutes, a.max_epochs = 5.0, 3
    cfg = load_scenario("paper-real")
    with tempfile.TemporaryDirectory() as d:
        ensure_dataset(cfg, Path(d) / "data", a.minutes, seed=11)
        ds = load_dataset(Path(d) / "data")
        t0 = time.perf_counter()
        res = train_model(ds, horizon_s=14.0, hidden_layers=cfg.learning.hidden_layers,
                          max_epochs=a.max_epochs)
        wall = time.perf_counter() - t0
    print(json.dumps({"train_s": round(wall, 2), "samples": len(ds), "epochs": res.epochs,
                      "test_mse": round(res.test_mse, 6), "k": res.k}))


if __name__ == "__main__":
    main()
