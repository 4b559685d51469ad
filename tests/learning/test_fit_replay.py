"""`hrc-cell models check`: recorded shifts replayed through the model check
(runtime/learning/fitreplay.py) give what the running controller's check gave, and say how
close to its limits they came."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from runtime.controller.session import open_session
from runtime.controller.settings import StationConfig, parse_station
from runtime.dataset import load_dataset, read_events
from runtime.learning.fitreplay import place_starts, replay_fit
from runtime.learning.model import SlowdownModel

ROOT = Path(__file__).resolve().parents[2]
TASKS = 30
WINDOW = 10


@pytest.fixture(scope="module")
def shift(cell_model, tmp_path_factory):
    """(model, cfg, data dir): greedy with ``cell_model``'s model for 30 tasks of the simulated
    cell it was trained for, the controller's model check on a window of 10."""
    model_dir, _, cfg = cell_model
    out = tmp_path_factory.mktemp("shift") / "data"
    station = replace(StationConfig(), controller=replace(StationConfig().controller,
                                                          model_check_window=WINDOW))
    s = open_session(cfg, station, backend="sim", mode="execute", policy="greedy",
                     model_dir=model_dir, out=out, max_tasks=TASKS, seed=5, web=False,
                     keyboard=False, autostart=True)
    try:
        s.run()
    finally:
        s.close()
    return SlowdownModel.load(model_dir, cfg), cfg, out


def test_the_replay_checks_what_the_controller_checked(shift):
    model, cfg, data = shift
    live = [e for e in read_events(data) if e["kind"] == "model_check"]
    assert len(live) == TASKS
    t, pred, real = place_starts(model, load_dataset(data), cfg.robot.pick_position_m)
    # every place but the recording's first (no human velocity yet for the model's inputs)
    assert len(t) >= TASKS - 1
    matched = 0
    for e in live:
        j = int(np.argmin(np.abs(t - e["decision_t_s"])))
        if abs(t[j] - e["decision_t_s"]) > 0.15:
            continue
        matched += 1
        # the same inputs up to the samples' rounding; the realized duration to a sample
        assert pred[j] == pytest.approx(e["predicted"], rel=0.005, abs=0.02)
        assert real[j] == pytest.approx(e["realized"], abs=0.25)
    assert matched >= TASKS - 1
    rep = replay_fit(model, [data], cfg, window=WINDOW)
    ratios = [e["ratio"] for e in live if e["ratio"] is not None][WINDOW - 1:]
    assert rep.errors.seen >= TASKS - 1 and len(rep.errors.value) >= len(ratios) - 1
    assert max(rep.errors.value) == pytest.approx(max(ratios), rel=0.3)


def test_an_unchanged_shift_has_headroom_and_halved_operations_alarm(shift, tmp_path):
    model, cfg, data = shift
    s = replay_fit(model, [data], cfg, window=WINDOW).summary()
    ops = s["operations"]
    assert ops["full_windows"] > 0 and ops["alarms"] == 0 and ops["max"] < 2.5
    assert ops["headroom_x"] > 1.0
    assert s["errors"]["alarms"] == 0
    assert any(a.startswith("operations:") and "below the limit" in a for a in s["advice"])
    # the operator's habits changed: every operation half as long (the buttons' times
    # compressed), the place motions as recorded
    changed = tmp_path / "habits"
    shutil.copytree(data, changed)
    ev = read_events(data)
    t0 = min(e["t_s"] for e in ev if e["kind"] == "button")
    lines = []
    for e in ev:
        if e["kind"] == "button":
            e = {**e, "t_s": t0 + 0.5 * (e["t_s"] - t0)}
        lines.append(json.dumps(e))
    (changed / "events.jsonl").write_text("\n".join(lines) + "\n")
    s2 = replay_fit(model, [changed], cfg, window=WINDOW).summary()
    assert s2["operations"]["alarms"] >= 1 and s2["operations"]["max"] > 2.5
    # a limit under what the unchanged shift reached: the advice says to raise it
    low = replay_fit(model, [data], cfg, window=WINDOW,
                     operations_limit=0.9 * ops["max"]).summary()
    assert low["operations"]["alarms"] >= 1
    assert any("set [controller] model_check_operations_limit to at least" in a
               for a in low["advice"])


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "runtime.cli", "models", "check", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_the_command_reports_and_refuses_another_cells_data(shift, cell_model, tmp_path):
    model_dir, _, _ = cell_model
    _, _, data = shift
    st = tmp_path / "station.toml"
    st.write_text("[controller]\nmodel_check_window = 10\nmodel_check_operations_limit = 3.0\n")
    r = _cli(str(model_dir), "--data", str(data), "--station", str(st), "--out",
             str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["errors"]["window"] == 10 and out["operations"]["limit"] == 3.0
    assert out["errors"]["full_windows"] > 0 and out["operations"]["full_windows"] > 0
    assert json.loads((tmp_path / "rep" / "check.json").read_text()) == out
    assert (tmp_path / "rep" / "check.png").stat().st_size > 0
    other = tmp_path / "other"
    shutil.copytree(data, other)
    meta = json.loads((other / "meta.json").read_text())
    meta["ops"] = list(reversed(meta["ops"]))
    (other / "meta.json").write_text(json.dumps(meta))
    r = _cli(str(model_dir), "--data", str(other), "--scenario", "paper-real")
    assert r.returncode == 2
    assert "meta.json" in r.stderr and "ops" in r.stderr and "another cell" in r.stderr


def test_the_operations_limits_are_station_settings():
    from runtime.config import load_scenario

    cfg = load_scenario("paper-real")
    st = parse_station({"controller": {"model_check_operations_window": 12,
                                       "model_check_operations_limit": 3.5}}, "st.toml", cfg)
    assert (st.controller.model_check_operations_window,
            st.controller.model_check_operations_limit) == (12, 3.5)
    for bad in ({"model_check_operations_limit": 1.0}, {"model_check_operations_window": 0}):
        with pytest.raises(ValueError, match=f"st.toml.*{next(iter(bad))}"):
            parse_station({"controller": bad}, "st.toml", cfg)


def test_the_command_takes_the_registrys_current_model(shift, registry, tmp_path):
    _, _, data = shift
    r = _cli("--registry", str(registry.root), "--data", str(data))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert Path(out["model"]) == registry.model_dir(registry.current())
    r = _cli("--registry", str(registry.root), "m9999", "--data", str(data))
    assert r.returncode == 2 and "m9999" in r.stderr
    r = _cli("--data", str(data))
    assert r.returncode == 2 and "name a model directory" in r.stderr
