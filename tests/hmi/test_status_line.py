"""The terminal status line."""

from __future__ import annotations

import io

from runtime.hmi.status import StatusLine, format_status

SNAP = {"t_s": 12.3, "state": "placing", "s": 0.75, "h_op_name": "packing", "box": "box2",
        "last_box": "box2", "predictions": {"box1": 0.61, "box2": 0.82, "box3": None},
        "tasks_done": 4, "max_tasks": 40, "policy": "greedy", "pause_reasons": [],
        "fault": None, "warnings": {}}


def test_the_line_shows_state_s_box_and_predictions():
    line = format_status(SNAP)
    for part in ("placing", "s=0.75", "op=packing", "box=box2", "box1:0.61", "box2:0.82",
                 "box3:-", "tasks=4/40", "policy=greedy"):
        assert part in line
    paused = format_status({**SNAP, "state": "paused", "pause_reasons": ["protective_stop"],
                            "warnings": {"human": "no fresh human estimate"}}, width=300)
    assert "PAUSED:protective_stop" in paused and "WARN: no fresh human estimate" in paused
    assert len(format_status({**SNAP, "fault": "x" * 500}, width=80)) == 80
    assert "fit=" not in line  # no model check (no model, or not one full check yet)
    fit = {"checks": 31, "window": 30, "recent_mse": 0.05, "baseline_mse": 0.0173,
           "ratio": 2.89, "drifted": False}
    assert "fit=2.9x" in format_status({**SNAP, "model_fit": fit}, width=300)


def test_on_a_pipe_a_line_is_written_only_when_something_changes():
    out = io.StringIO()
    sl = StatusLine(out)
    for _ in range(5):
        sl.update(SNAP)
    sl.update({**SNAP, "tasks_done": 5})
    sl.update({**SNAP, "tasks_done": 5, "s": 0.25})  # s alone is not worth a log line
    assert out.getvalue().count("\n") == 2 and sl.lines == 2
