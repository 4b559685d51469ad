"""``/cell/state``: what the cell is doing, from the controller's status snapshot (a plain
dict): the state machine's state, s, the speed slider, the current operation, the task, the
chosen box, pause reasons, the fault and the warnings. Nothing here imports ``runtime``."""

from __future__ import annotations

TOPIC = "/cell/state"


def state_message(snapshot: dict) -> dict:
    fit = snapshot.get("model_fit") or {}
    warnings = dict(snapshot.get("warnings") or {})
    return {
        "t_s": snapshot.get("t_s"), "state": snapshot.get("state"),
        "mode": snapshot.get("mode"), "policy": snapshot.get("policy"),
        "s": snapshot.get("s"), "speed_slider": snapshot.get("slider"),
        "operation": snapshot.get("h_op_name"), "task": snapshot.get("task"),
        "tasks_done": snapshot.get("tasks_done"),
        "box": snapshot.get("box") or snapshot.get("last_box"),
        "pause_reasons": list(snapshot.get("pause_reasons") or []),
        "fault": snapshot.get("fault"), "warnings": warnings,
        "warning_count": len(warnings), "model_fit_ratio": fit.get("ratio"),
    }
