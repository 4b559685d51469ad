"""The JSON schemas of a session file's channels (MCAP ``jsonschema`` encoding).

One channel per recorded call kind, ``/calls/<device>.<method>``, whose message is
``{"a": [arguments], "r": result}`` or ``{"a": [...], "e": [class, text, "device"|"other"]}``;
and the channels people look at: ``/cell/state``, ``/cell/decision``, ``/cell/model_check``,
``/cell/trial``
(``/cell/scene`` is a Foxglove ``SceneUpdate``, whose schema comes with the Foxglove SDK).
"""

from __future__ import annotations

import json

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": {"type": ["number", "null"]}}  # NaN is written as null
_OPT_VEC = {"type": ["array", "null"], "items": _NUM}
_STR = {"type": "string"}
_INT = {"type": "integer"}
_BOOL = {"type": "boolean"}


def _obj(props: dict, required: tuple[str, ...] | None = None) -> dict:
    return {"type": "object", "properties": props,
            "required": list(props if required is None else required)}


ROBOT_STATE = _obj({
    "t_s": _NUM, "q_rad": _VEC, "tcp_pose": _VEC, "x_r_m": _VEC, "speed_scaling": _NUM,
    "speed_slider": _NUM, "speed_scaling_combined": _NUM, "protective_stop": _BOOL,
    "emergency_stop": _BOOL, "program_running": _BOOL, "robot_mode": _INT, "safety_mode": _INT,
    "runtime_state": _INT, "digital_inputs": _INT, "controller_time_s": _NUM,
    "connected": _BOOL})
MOTION_STATUS = _obj({"state": _STR, "progress": _NUM, "target": _OPT_VEC,
                      "message": _STR})
HUMAN_ESTIMATE = _obj({"t_s": _NUM, "status": _STR, "position_m": _OPT_VEC,
                       "confidence": _NUM, "frame_index": _INT, "dropped_frames": _INT})
BUTTON_EVENTS = {"type": "array", "description": "[t_s, button, source] per press",
                 "items": {"type": "array"}}
COMMANDS = {"type": "array", "description": "[command, source] per command",
            "items": {"type": "array", "items": _STR}}
STAGED = {"type": ["object", "null"], "description": "the policy switch applied here",
          "properties": {"policy": _STR, "model": {"type": ["string", "null"]}, "mode": _STR,
                         "label": _STR}}
DECISION_TAKEN = _obj({"action": _INT, "info": {"type": "object"}})
NONE = {"type": "null"}

#: the result schema of each recorded call kind
RESULTS: dict[tuple[str, str], dict] = {
    ("clock", "now_s"): _NUM,
    ("robot", "read_latest"): ROBOT_STATE,
    ("robot", "motion_status"): MOTION_STATUS,
    ("robot", "move_l"): NONE, ("robot", "move_j"): NONE, ("robot", "stop"): NONE,
    ("robot", "connect"): NONE, ("robot", "reconnect"): NONE, ("robot", "recover"): NONE,
    ("tracker", "read_latest"): HUMAN_ESTIMATE,
    ("buttons", "poll"): BUTTON_EVENTS,
    ("controller", "commands"): COMMANDS,
    ("controller", "staged"): STAGED,
    ("controller", "decision"): DECISION_TAKEN,
    ("controller", "recovery"): _STR,
    ("controller", "reconnect"): _STR,
}


def call_schema(device: str, method: str) -> dict:
    """The schema of a ``/calls/device.method`` message."""
    return {"title": f"hrc-cell call {device}.{method}", "type": "object",
            "properties": {"a": {"type": "array", "description": "the call's arguments"},
                           "r": RESULTS[(device, method)],
                           "e": {"type": "array", "items": _STR,
                                 "description": "[error class, text, device|other]"}},
            "required": ["a"]}


STATE = {"title": "hrc-cell cell state", **_obj({
    "t_s": _NUM, "state": _STR, "mode": _STR, "policy": _STR, "s": {"type": ["number", "null"]},
    "speed_slider": {"type": ["number", "null"]}, "operation": {"type": ["string", "null"]},
    "task": _INT, "tasks_done": _INT, "box": {"type": ["string", "null"]},
    "pause_reasons": {"type": "array", "items": _STR},
    "fault": {"type": ["string", "null"]},
    "warnings": {"type": "object", "additionalProperties": _STR},
    "warning_count": _INT}, required=("t_s", "state"))}

_OPT_NUM = {"type": ["number", "null"]}
CPU = {"title": "hrc-cell CPU per process", **_obj({
    "t_s": _OPT_NUM, "sample": _INT, "interval_s": _NUM,
    "busy_pct": {**_OPT_NUM, "description": "the PC, all cores: 100 = every core busy"},
    "cores": _INT, "short": {"type": ["string", "null"],
                             "description": "the process short of CPU, if one is"},
    "text": _STR,
    "processes": {"type": "object", "additionalProperties": _obj({
        "pid": _INT, "cpu_pct": {**_NUM, "description": "CPU used, % of one core"},
        "wait_pct": {**_OPT_NUM, "description": "its threads' time waiting for a core, % of "
                                                "the interval (summed over threads)"},
        "wait_ms_per_run": _OPT_NUM}, required=("pid", "cpu_pct"))}},
    required=("sample", "processes"))}

_OPT_STR = {"type": ["string", "null"]}
TRIAL = {"title": "hrc-cell field trial", **_obj({
    "t_s": _OPT_NUM, "trial_id": _INT, "arm_a": _STR, "arm_b": _STR,
    "tasks": {**_INT, "description": "tasks counted so far"},
    "tasks_a": _INT, "tasks_b": _INT, "blocks": _INT,
    "mean_a_s": _OPT_NUM, "mean_b_s": _OPT_NUM,
    "diff_s": {**_OPT_NUM, "description": "the estimate of mean(A) - mean(B), s per task"},
    "lo_s": {**_OPT_NUM, "description": "its always-valid interval's lower end"},
    "hi_s": {**_OPT_NUM, "description": "and upper end"},
    "margin_s": _NUM, "alpha": _NUM, "max_tasks": _INT,
    "verdict": {"enum": ["A", "B", "equivalent", "undecided", None]},
    "winner": {"enum": ["A", "B", None]}, "winner_policy": _OPT_STR,
    "next_arm": {"enum": ["A", "B", None]}, "excluded": _INT, "running": _BOOL, "text": _STR},
    required=("trial_id", "tasks", "running"))}

DECISION = {"title": "hrc-cell decision", **_obj({
    "t_s": _NUM, "task": _INT, "box": _INT, "box_name": _STR, "policy": _STR,
    "prediction_kind": {"enum": ["mean_s", "value"]},
    "scores": {"type": "array", "items": {"type": ["number", "null"]},
               "description": "per box: the predicted mean s (greedy) or value (Monte Carlo)"},
    "box_names": {"type": "array", "items": _STR},
    "human_fresh": _BOOL, "h_op": {"type": ["integer", "null"]},
    "context_t_s": _NUM, "info": {"type": "object"}}, required=("t_s", "box"))}

MODEL_CHECK = {"title": "hrc-cell model check", **_obj({
    "t_s": _NUM, "decision_t_s": _NUM, "box": _INT, "predicted": _NUM, "realized": _NUM,
    "recent_mse": {"type": ["number", "null"]}, "ratio": {"type": ["number", "null"]}},
    required=("t_s", "predicted", "realized"))}


def encoded(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
