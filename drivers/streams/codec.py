"""How each recorded device call's result is written as JSON and read back.

``CALLS`` maps ``(device, method)`` to ``(encode, decode)``: dataclass fields by name, arrays
as lists, enums by value. Floats round-trip exactly through JSON, so a replay feeds the
controller bit-identical readings. Nothing here imports ``runtime``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.base import (
    ButtonEvent,
    HumanEstimate,
    MotionState,
    MotionStatus,
    RobotState,
    TrackStatus,
)

#: the robot methods beyond the interface that the controller uses when a driver has them
ROBOT_EXTRAS = ("reconnect", "recover")

_ROBOT_ARRAYS = ("q_rad", "tcp_pose", "x_r_m")


def _floats(a: Any) -> list:
    """An array as a JSON list, NaN as null (strict JSON, which other tools read; NaN comes
    back from null through ``np.asarray(..., dtype=float)``)."""
    return [None if v != v else v for v in np.asarray(a, dtype=float).tolist()]


def _enc_robot(s: RobotState) -> dict:
    d = {k: getattr(s, k) for k in RobotState.__dataclass_fields__}
    for k in _ROBOT_ARRAYS:
        d[k] = _floats(d[k])
    for k, v in d.items():
        if isinstance(v, np.generic):
            d[k] = v.item()
    return d


def _dec_robot(d: dict) -> RobotState:
    d = dict(d)
    for k in _ROBOT_ARRAYS:
        d[k] = np.asarray(d[k], dtype=float)
    return RobotState(**d)


def _enc_status(s: MotionStatus) -> dict:
    return {"state": s.state.value, "progress": float(s.progress),
            "target": None if s.target is None else [float(v) for v in s.target],
            "message": s.message}


def _dec_status(d: dict) -> MotionStatus:
    return MotionStatus(MotionState(d["state"]), d["progress"],
                        None if d["target"] is None else tuple(d["target"]), d["message"])


def _enc_human(e: HumanEstimate) -> dict:
    return {"t_s": float(e.t_s), "status": e.status.value,
            "position_m": None if e.position_m is None else _floats(e.position_m),
            "confidence": float(e.confidence), "frame_index": int(e.frame_index),
            "dropped_frames": int(e.dropped_frames)}


def _dec_human(d: dict) -> HumanEstimate:
    return HumanEstimate(d["t_s"], TrackStatus(d["status"]),
                         None if d["position_m"] is None
                         else np.asarray(d["position_m"], dtype=float),
                         d["confidence"], d["frame_index"], d["dropped_frames"])


def _enc_events(events: list[ButtonEvent]) -> list:
    return [[float(e.t_s), e.button, e.source] for e in events]


def _dec_events(v: list) -> list[ButtonEvent]:
    return [ButtonEvent(float(t), str(b), str(s)) for t, b, s in v]


def _none(_v: Any) -> None:
    return None


def _enc_commands(cmds: list) -> list:
    return [[str(n), str(src)] for n, src in cmds]


def _dec_commands(v: list) -> list[tuple[str, str]]:
    return [(str(n), str(src)) for n, src in v]


def _enc_decision(d) -> dict:
    """A taken decision (``runtime.scheduling.base.Decision``): the box and the scalar part of
    its info (the rollout count, a fallback)."""
    return {"action": int(d.action),
            "info": {k: v for k, v in d.info.items() if isinstance(v, str | int | float)}}


def _dec_decision(v: dict) -> dict:
    if (not isinstance(v, dict) or isinstance(v.get("action"), bool)
            or not isinstance(v.get("action"), int) or not isinstance(v.get("info"), dict)):
        raise TypeError("expected {action: box index, info: {...}}")
    return dict(v)


def _opt_dict(v: dict | None) -> dict | None:
    if v is not None and not isinstance(v, dict):
        raise TypeError(f"expected an object or null, got {type(v).__name__}")
    return None if v is None else dict(v)


#: (device, method) -> (encode result, decode result)
CALLS: dict[tuple[str, str], tuple] = {
    ("clock", "now_s"): (float, float),
    ("robot", "read_latest"): (_enc_robot, _dec_robot),
    ("robot", "motion_status"): (_enc_status, _dec_status),
    ("robot", "move_l"): (_none, _none),
    ("robot", "move_j"): (_none, _none),
    ("robot", "stop"): (_none, _none),
    ("robot", "connect"): (_none, _none),
    ("robot", "reconnect"): (_none, _none),
    ("robot", "recover"): (_none, _none),
    ("tracker", "read_latest"): (_enc_human, _dec_human),
    ("buttons", "poll"): (_enc_events, _dec_events),
    ("controller", "commands"): (_enc_commands, _dec_commands),
    ("controller", "staged"): (_opt_dict, _opt_dict),
    ("controller", "decision"): (_enc_decision, _dec_decision),
    ("controller", "recovery"): (str, str),
    ("controller", "reconnect"): (str, str),
}
#: the device calls the controller's background jobs make (real time: on their own thread)
JOB_CALLS = {("robot", "recover"): "recovery", ("robot", "reconnect"): "reconnect",
             ("robot", "connect"): "reconnect"}


def _args(args: Sequence) -> list:
    return [np.asarray(a, dtype=float).tolist() if isinstance(a, list | tuple | np.ndarray)
            else float(a) for a in args]




def _same_args(a: list, b: list) -> bool:
    if len(a) != len(b):
        return False
    return all(np.allclose(np.asarray(x, dtype=float), np.asarray(y, dtype=float),
                           rtol=0.0, atol=1e-9) if np.shape(x) == np.shape(y) else False
               for x, y in zip(a, b, strict=True))


def _show(device: str, method: str, args: list) -> str:
    inner = ", ".join(json.dumps(np.round(np.asarray(a, dtype=float), 4).tolist()) for a in args)
    return f"{device}.{method}({inner})"


def _flat(args: Sequence, kwargs: dict) -> list:
    return [*args, *(kwargs[k] for k in sorted(kwargs))]
