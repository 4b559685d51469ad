"""`hrc-cell paper`'s Table I: the layer grid beside the paper's counts, on a little data."""

from __future__ import annotations

import json
from dataclasses import replace

from runtime.config import load_scenario
from runtime.experiments.paper import table1, table1_report
from runtime.learning.model import SlowdownModel


def test_table1_picks_the_grid_count_by_validation_mse_in_worker_processes(tmp_path):
    sim = load_scenario("paper-sim")
    sim = replace(sim, learning=replace(sim.learning, max_epochs=3))
    rows = table1(sim, tmp_path, minutes=6.0, ks=(3,), grid=(1, 2), workers=2)
    (row,) = rows
    assert row["k"] == 3 and row["paper_layers"] == 5 and row["paper_mse_x1e3"] == 3.22
    search = row["layer_search"]
    assert [e["hidden_layers"] for e in search] == [1, 2]
    pick = min(search, key=lambda e: e["val_mse_x1e3"])
    assert row["grid_layers"] == pick["hidden_layers"]
    assert row["grid_test_mse_x1e3"] == pick["test_mse_x1e3"]
    base = tmp_path / "sim-k3"
    # every network is on disk with the figures the row reports
    for name, layers, kind, mse in (
            ("model", 5, "random by sample", row["test_mse_x1e3"]),
            ("model-L1", 1, "random by sample", search[0]["test_mse_x1e3"]),
            ("model-L2", 2, "random by sample", search[1]["test_mse_x1e3"]),
            ("model-blocked", 5, "random by 60 s block of each recording",
             row["test_mse_blocked_x1e3"])):
        meta = json.loads((base / name / "model.json").read_text())
        assert meta["hidden_layers"] == layers and meta["split"]["kind"] == kind
        assert round(meta["test_mse"] * 1e3, 3) == mse
        SlowdownModel.load(base / name)
    # the same trainings in this process give the same figures (seeded, one thread each)
    again = table1(sim, tmp_path / "again", minutes=6.0, ks=(3,), grid=(1, 2), workers=1)
    assert again == rows
    lines = table1_report(rows)
    assert "over 1, 2 layers" in lines[2]
    assert lines[-1].startswith(f"| 3 | {row['k_estimated']} | 5 | {row['test_mse_x1e3']:.2f} "
                                f"| {row['grid_layers']} |")
