"""The field trial end to end on the emulator backend: the real ur_rtde client against the UR
controller emulator process on loopback (started by the session), a few tasks with the
verdict forced by the station's task limit, then the station's preferred arm."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from runtime.config import load_config
from runtime.controller.session import open_session
from runtime.controller.settings import parse_station
from runtime.dataset import read_events
from runtime.fieldtrial.report import write_report

pytestmark = pytest.mark.timeout(240)

CELL = Path(__file__).resolve().parents[1] / "controller" / "fast-cell.toml"


def test_a_trial_on_the_emulator_ends_at_its_task_limit_and_runs_the_preferred_arm(tmp_path):
    cfg = load_config(CELL)
    # 4 tasks of trial; no verdict possible before 3 blocks: the limit decides
    station = parse_station({"robot": {"connect_timeout_s": 10.0},
                             "trial": {"max_tasks": 4, "min_blocks": 3, "prefer": "first"}},
                            "test-station", cfg)
    out = tmp_path / "data"
    s = open_session(cfg, station, backend="emulator", mode="execute", out=out, max_tasks=6,
                     seed=5, web=False, keyboard=False, autostart=True,
                     trial="round-robin,reactive", record_streams=tmp_path / "s")
    try:
        assert s.backend.emulator.started and s.backend.robot.is_connected
        s.run()
        ctl = s.controller
        assert ctl.tasks_done == 6 and ctl.fault_reason is None
        snap = s.feed.snapshot(history=False)["field_trial"]
    finally:
        s.close()
    ev = read_events(out)
    tasks = [e for e in ev if e["kind"] == "trial_task"]
    assert len(tasks) == 4 and all(e["counted"] for e in tasks)
    assert sorted(e["arm"] for e in tasks) == ["A", "A", "B", "B"]
    (verdict,) = [e for e in ev if e["kind"] == "field_trial" and "winner" in e]
    assert verdict["verdict"] == "undecided" and verdict["state"]["tasks"] == 4
    assert verdict["winner_policy"] == "round-robin"  # prefer = "first"
    starts = [e for e in ev if e["kind"] == "task_start"]
    assert [e["policy"] for e in starts[4:]] == ["round-robin", "round-robin"]
    assert snap["verdict"] == "undecided" and snap["winner_policy"] == "round-robin"
    # the session file holds the trial's channel, a message per trial task
    from mcap.reader import make_reader

    with open(tmp_path / "s" / "session.mcap", "rb") as f:
        msgs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(
            topics=["/cell/trial"])]
    assert [m["tasks"] for m in msgs][-1] == 4 and {1, 2, 3, 4} <= {m["tasks"] for m in msgs}
    assert msgs[-1]["verdict"] == "undecided" and msgs[-1]["arm_a"] == "round-robin"
    rep = write_report(out)
    assert rep.verdict == "undecided" and rep.tasks == 4 and rep.png.exists()
