"""Recording every input stream of a session, and replaying it through the same interfaces.

A *stream recording* is one append-only JSON-lines file, ``streams.jsonl``, holding every call
the cell controller made on its devices, in the order it made them, with what each returned:
the clock's ``now_s``, the robot's ``read_latest`` / ``motion_status`` / commands, the human
tracker's ``read_latest``, the operator buttons' ``poll``, connects and recoveries, and the
errors any of them raised. :func:`tap` wraps a backend's devices so that they write it while
the session runs; :class:`StreamReplay` reads it back and gives out replay devices that
implement the same :mod:`drivers.base` interfaces, so the controller runs on a recording
exactly as it ran on the devices.

Format (version 2)::

    line 1   {"format": "hrc-cell-streams", "version": 1, "meta": {...}}
    line n   {"d": DEVICE, "m": METHOD, "a": ARGS, "r": RESULT}     or ... "e": ERROR

``DEVICE`` is ``clock``, ``robot``, ``tracker``, ``buttons`` or ``controller`` (the operator
commands the controller took in a tick, from the web page or the API, the policy switch it
applied at a task boundary, and what the tick took from work done off it, when it took it:
a scheduling decision, a background job's result (see ``StreamWriter.commands``, ``.staged``
and ``.taken``); ``ARGS`` the
call's arguments (commands only, else ``[]``); ``RESULT`` the JSON form of the returned value
(see the ``_enc_*`` functions: dataclass fields by name, arrays as lists, enums by value);
``ERROR`` ``[class name, text, "device" | "other"]`` (replayed by :func:`_recorded_error`).
``meta`` says which of :data:`ROBOT_EXTRAS` the robot driver had and whether it reconnects by
itself, so the replayed controller takes the same paths, and how the session was set up
(``session``: the replay's defaults). Floats round-trip exactly, so a replay feeds the
controller bit-identical readings. Each line is flushed when written; a crash loses at most
the line being written, and the reader sets a partial last line aside.

Replay is strict: every call must be the next one recorded (same device, method and, for a
command, the same arguments); the first call that differs raises :class:`StreamDivergence`
naming the file, the line and both calls. So a replay with the recorded policy and seed
reproduces the session, and a replay with another model stops where that model first decides
otherwise. The replay runs the tick loop as it was recorded (real time or virtual time, from
``meta``) but as fast as the CPU allows, since the clock is the recorded one. A scheduling
decision is taken at the tick the recording took it (the replay waits for the policy if it is
slower here, and holds its result if it is faster), and it must choose the recorded box, else
:class:`StreamDivergence` names the line and both boxes. An anytime policy (Monte Carlo, which
in real time plans on a worker thread for as long as its budget or the pick allows) is given
the rollout count the live decision reached instead of its time budget
(``DecisionContext.budget_rollouts``), so it decides as it did live. A background job (a
recovery or a reconnect, on its own thread in real time) is replayed where its device call was
recorded (:meth:`StreamReplay.start_job`), and its result is given at the tick that took it
live (``controller.recovery`` / ``controller.reconnect`` records, :meth:`StreamWriter.taken`).

Version 1 recordings (before decisions were recorded) are refused by name: record again.

Nothing here imports ``runtime``.
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from drivers.base import (
    ButtonEvent,
    ButtonSource,
    Clock,
    DeviceError,
    DeviceNotConnectedError,
    FlagConnection,
    HumanEstimate,
    HumanTracker,
    MotionState,
    MotionStatus,
    Robot,
    RobotState,
    TrackStatus,
)

FORMAT = "hrc-cell-streams"
VERSION = 2
FILE = "streams.jsonl"
ERRORS = {"DeviceError": DeviceError, "DeviceNotConnectedError": DeviceNotConnectedError}
#: the robot methods beyond the interface that the controller uses when a driver has them
ROBOT_EXTRAS = ("reconnect", "recover")


class RecordedError(RuntimeError):
    """Replays an exception other than a device error that a recorded call raised."""


class StreamError(ValueError):
    """A stream recording that cannot be read (names the file, the line and the field)."""

    def __init__(self, path: Path | str, line: int, field: str, message: str) -> None:
        super().__init__(f"{path}: line {line}: {field}: {message}")
        self.path, self.line, self.field = Path(path), line, field


class StreamDivergence(RuntimeError):
    """The replayed controller made another call than the recorded one."""


class StreamEnd(RuntimeError):
    """The recording has no more calls: the replay is over."""


# --------------------------------------------------------------------------- encoding

_ROBOT_ARRAYS = ("q_rad", "tcp_pose", "x_r_m")


def _enc_robot(s: RobotState) -> dict:
    d = {k: getattr(s, k) for k in RobotState.__dataclass_fields__}
    for k in _ROBOT_ARRAYS:
        d[k] = np.asarray(d[k], dtype=float).tolist()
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
            "position_m": None if e.position_m is None
            else np.asarray(e.position_m, dtype=float).tolist(),
            "confidence": float(e.confidence), "frame_index": int(e.frame_index),
            "dropped_frames": int(e.dropped_frames)}


def _dec_human(d: dict) -> HumanEstimate:
    return HumanEstimate(d["t_s"], TrackStatus(d["status"]),
                         None if d["position_m"] is None else np.asarray(d["position_m"]),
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


# --------------------------------------------------------------------------- recording


class StreamWriter:
    """Appends calls to ``DIR/streams.jsonl`` (a new file: an existing one is refused, so a
    recording is never overwritten), flushing every line; thread-safe."""

    replaying = False

    def __init__(self, directory: str | Path, meta: dict) -> None:
        self.path = Path(directory) / FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "x", encoding="utf-8")  # noqa: SIM115 (closed in close())
        self._lock = threading.Lock()
        self._write({"format": FORMAT, "version": VERSION, "meta": meta})

    def _write(self, obj: dict) -> None:
        with self._lock:
            if self._f.closed:
                return
            self._f.write(json.dumps(obj, separators=(",", ":")) + "\n")
            self._f.flush()

    def call(self, device: str, method: str, fn, args: Sequence = ()):
        """Run ``fn()`` and record the call, its result or the exception it raised."""
        enc = CALLS[(device, method)][0]
        rec: dict = {"d": device, "m": method, "a": _args(args)}
        try:
            out = fn()
        except Exception as e:
            kind = "device" if isinstance(e, DeviceError) else "other"
            self._write({**rec, "e": [type(e).__name__, str(e), kind]})
            raise
        self._write({**rec, "r": enc(out)})
        return out

    def commands(self, drain) -> list:
        """The operator commands ``drain()`` takes from the controller's queue, recorded."""
        return self.call("controller", "commands", drain)

    def staged(self, take) -> dict | None:
        """The policy switch ``take()`` applies at this task boundary (a dict, or None),
        recorded."""
        return self.call("controller", "staged", take)

    def taken(self, method: str, take):
        """``take()``: what the tick takes now from work done off it (a decision, a background
        job's result), or None while there is none. Recorded when there is one, or when
        ``take()`` raised, so that a replay gives it at this tick (:meth:`StreamReplay.taken`;
        ``method``: ``decision``, ``recovery`` or ``reconnect``)."""
        try:
            v = take()
        except Exception as e:
            def again(err: Exception = e):
                raise err
            return self.call("controller", method, again)
        return None if v is None else self.call("controller", method, lambda: v)

    def decision(self, planner):
        """``planner.poll()`` (a ``runtime.controller.planner.DecisionRunner``): the decision if
        it is ready, else None; recorded when there is one."""
        return self.taken("decision", planner.poll)

    def decision_context(self, ctx):
        """The context a decision is started on, unchanged (a replay sets its budget)."""
        return ctx

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                os.fsync(self._f.fileno())
                self._f.close()


class _TapClock(Clock):
    def __init__(self, inner: Clock, w: StreamWriter) -> None:
        self.inner, self.w = inner, w

    def now_s(self) -> float:
        return self.w.call("clock", "now_s", self.inner.now_s)

    def sleep_until(self, t_s: float) -> None:
        self.inner.sleep_until(t_s)


class _Tap:
    """Forwards connect / disconnect / is_connected to the wrapped device (unrecorded: the
    controller does not call them while it runs; the robot's connect is recorded)."""

    def __init__(self, inner, w: StreamWriter) -> None:
        self.inner, self.w = inner, w
        self.name = inner.name

    def connect(self) -> None:
        self.inner.connect()

    def disconnect(self) -> None:
        self.inner.disconnect()

    @property
    def is_connected(self) -> bool:
        return self.inner.is_connected


class _TapRobot(_Tap, Robot):
    def __init__(self, inner: Robot, w: StreamWriter) -> None:
        super().__init__(inner, w)
        self.cfg = getattr(inner, "cfg", None)  # the controller asks whether it reconnects itself
        for m in robot_extras(inner):
            setattr(self, m, self._method(m))

    def _method(self, m: str):
        def call(*args, **kwargs):
            return self.w.call("robot", m, lambda: getattr(self.inner, m)(*args, **kwargs),
                               _flat(args, kwargs))
        return call

    def connect(self) -> None:
        self.w.call("robot", "connect", self.inner.connect)

    def read_latest(self) -> RobotState:
        return self.w.call("robot", "read_latest", self.inner.read_latest)

    def move_l(self, pose: Sequence[float], speed_mps: float, accel_mps2: float) -> None:
        self.w.call("robot", "move_l", lambda: self.inner.move_l(pose, speed_mps, accel_mps2),
                    (pose, speed_mps, accel_mps2))

    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        self.w.call("robot", "move_j", lambda: self.inner.move_j(q_rad, speed_radps,
                                                                 accel_radps2),
                    (q_rad, speed_radps, accel_radps2))

    def motion_status(self) -> MotionStatus:
        return self.w.call("robot", "motion_status", self.inner.motion_status)

    def stop(self) -> None:
        self.w.call("robot", "stop", self.inner.stop)


class _TapTracker(_Tap, HumanTracker):
    def read_latest(self) -> HumanEstimate:
        return self.w.call("tracker", "read_latest", self.inner.read_latest)


class _TapButtons(_Tap, ButtonSource):
    def poll(self) -> list[ButtonEvent]:
        return self.w.call("buttons", "poll", self.inner.poll)


def robot_extras(robot: Robot) -> list[str]:
    """Which of :data:`ROBOT_EXTRAS` ``robot`` has."""
    return [m for m in ROBOT_EXTRAS if callable(getattr(robot, m, None))]


def robot_meta(robot: Robot) -> dict:
    """What a replay must know of the robot driver (goes into the writer's ``meta``)."""
    return {"robot": robot.name, "robot_extras": robot_extras(robot),
            "robot_reconnects_itself": bool(getattr(getattr(robot, "cfg", None), "reconnect",
                                                    False))}


def _flat(args: Sequence, kwargs: dict) -> list:
    return [*args, *(kwargs[k] for k in sorted(kwargs))]


def tap(clock: Clock, robot: Robot, tracker: HumanTracker, buttons: ButtonSource,
        writer: StreamWriter) -> tuple[Clock, Robot, HumanTracker, ButtonSource]:
    """The same devices, each call also written to ``writer`` (whose ``meta`` should hold
    :func:`robot_meta`)."""
    return (_TapClock(clock, writer), _TapRobot(robot, writer), _TapTracker(tracker, writer),
            _TapButtons(buttons, writer))


# --------------------------------------------------------------------------- replay


def read_meta(directory: str | Path) -> dict:
    """The ``meta`` of a stream recording, from its first line only."""
    path = Path(directory) / FILE
    try:
        with open(path, "rb") as f:
            first = f.readline()
    except FileNotFoundError:
        raise StreamError(path, 0, "(file)", "missing: not a stream recording") from None
    try:
        head = json.loads(first)
    except ValueError as e:
        raise StreamError(path, 1, "(header)", f"not JSON: {e}") from None
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise StreamError(path, 1, "format", f"expected {FORMAT!r}")
    meta = head.get("meta")
    if not isinstance(meta, dict):
        raise StreamError(path, 1, "meta", "expected an object")
    return meta


class StreamReplay:
    """A stream recording read back (validated line by line; a partial last line, from a crash
    while writing, is set aside and said in ``partial_tail``), and its replay devices."""

    replaying = True

    def __init__(self, directory: str | Path) -> None:
        self.path = Path(directory) / FILE
        if not self.path.is_file():
            raise StreamError(self.path, 0, "(file)", "missing: not a stream recording")
        raw = self.path.read_bytes()
        lines = raw.split(b"\n")
        self.partial_tail = lines[-1] != b""  # no newline at the end: cut while written
        lines = lines[:-1]
        if not lines:
            raise StreamError(self.path, 1, "(header)", "empty file")
        try:
            head = json.loads(lines[0])
        except ValueError as e:
            raise StreamError(self.path, 1, "(header)", f"not JSON: {e}") from None
        if not isinstance(head, dict) or head.get("format") != FORMAT:
            raise StreamError(self.path, 1, "format", f"expected {FORMAT!r}")
        if head.get("version") == 1:
            raise StreamError(self.path, 1, "version", "version 1, recorded before scheduling "
                              f"decisions were; this hrc-cell replays version {VERSION}: record "
                              "the session again")
        if head.get("version") != VERSION:
            raise StreamError(self.path, 1, "version",
                              f"unsupported version {head.get('version')!r}")
        self.meta: dict = head.get("meta") or {}
        self.records: list[dict] = []
        for n, line in enumerate(lines[1:], start=2):
            self.records.append(self._parse(n, line))
        self.pos = 0
        self.diverged: str | None = None  # the first divergence; later calls repeat it
        self._lock = threading.Lock()
        self._jobs: dict = {}  # background jobs waiting for their recorded place

    def _parse(self, n: int, line: bytes) -> dict:
        try:
            rec = json.loads(line)
        except ValueError as e:
            raise StreamError(self.path, n, "(line)", f"not JSON: {e}") from None
        if not isinstance(rec, dict):
            raise StreamError(self.path, n, "(line)", "expected a JSON object")
        key = (rec.get("d"), rec.get("m"))
        if key not in CALLS:
            raise StreamError(self.path, n, "d/m", f"unknown call {key[0]}.{key[1]}")
        if not isinstance(rec.get("a"), list):
            raise StreamError(self.path, n, "a", "expected the call's arguments (a list)")
        if "e" in rec:
            e = rec["e"]
            if not (isinstance(e, list) and len(e) == 3 and all(isinstance(v, str) for v in e)
                    and e[2] in ("device", "other")):
                raise StreamError(self.path, n, "e", 'expected [error class, text, "device" '
                                  'or "other"]')
        elif "r" not in rec:
            raise StreamError(self.path, n, "r", "missing: neither a result nor an error")
        else:
            try:
                rec["r"] = CALLS[key][1](rec["r"])
            except (KeyError, TypeError, ValueError) as e:
                raise StreamError(self.path, n, "r", f"malformed {key[0]}.{key[1]} result: "
                                  f"{e!r}") from None
        rec["line"] = n
        return rec

    def summary(self) -> dict:
        """What the recording holds (``hrc-cell streams``): its meta, the span of the clock,
        the number of calls of each kind, the errors, the operator commands, the policy
        switches and the decisions taken, each with its line."""
        clock = [r["r"] for r in self.records if r["d"] == "clock" and "r" in r]
        kinds: dict[str, int] = {}
        for r in self.records:
            key = f"{r['d']}.{r['m']}"
            kinds[key] = kinds.get(key, 0) + 1
        return {
            "path": str(self.path), "meta": self.meta, "calls": len(self.records),
            "partial_tail": self.partial_tail,
            "clock_s": None if not clock else [round(clock[0], 3), round(clock[-1], 3)],
            "duration_s": None if not clock else round(clock[-1] - clock[0], 3),
            "calls_by_kind": dict(sorted(kinds.items())),
            "errors": [{"line": r["line"], "call": f"{r['d']}.{r['m']}", "error": r["e"][0],
                        "text": r["e"][1]} for r in self.records if "e" in r],
            "commands": [{"line": r["line"], "commands": [c[0] for c in r["r"]]}
                         for r in self.records if r["d"] == "controller"
                         and r["m"] == "commands" and r.get("r")],
            "policy_switches": [{"line": r["line"], **r["r"]} for r in self.records
                                if r["d"] == "controller" and r["m"] == "staged" and r.get("r")],
            "decisions": [{"line": r["line"], "box": r["r"]["action"], **r["r"]["info"]}
                          for r in self.records if r["d"] == "controller"
                          and r["m"] == "decision" and r.get("r")],
        }

    @property
    def remaining(self) -> int:
        return len(self.records) - self.pos

    def call(self, device: str, method: str, args: Sequence = ()):
        """The recorded outcome of the next call, which must be this one. A background job
        (:meth:`start_job`) whose device call is the next record runs first, here."""
        while (job := self._due_job(device, method)) is not None:
            job()
        with self._lock:
            if self.diverged is not None:
                if (device, method) == ("robot", "stop"):
                    return None  # stopping after a divergence: there is no robot to stop
                raise StreamDivergence(self.diverged)
            if self.pos >= len(self.records):
                raise StreamEnd(f"{self.path}: end of the recording ({len(self.records)} calls)")
            rec = self.records[self.pos]
            want = (device, method, _args(args))
            have = (rec["d"], rec["m"], rec["a"])
            if have[:2] != want[:2] or not _same_args(have[2], want[2]):
                self.diverged = (f"{self.path}: line {rec['line']}: the controller called "
                                 f"{_show(*want)} where the recording has {_show(*have)}")
                raise StreamDivergence(self.diverged)
            self.pos += 1
        if "e" in rec:
            raise _recorded_error(*rec["e"])
        return rec["r"]

    def _due_job(self, device: str, method: str):
        """The pending job whose device call the next record is (and not the call asked for
        now, which may be the job's own), taken off the pending ones."""
        with self._lock:
            if not self._jobs or self.pos >= len(self.records):
                return None
            rec = self.records[self.pos]
            name = JOB_CALLS.get((rec["d"], rec["m"]))
            if name is None or name not in self._jobs or (rec["d"], rec["m"]) == (device, method):
                return None
            return self._jobs.pop(name)

    def start_job(self, name: str, fn) -> None:
        """Replay a background job (``name``: ``recovery`` or ``reconnect``) that live ran on
        its own thread: ``fn`` runs when the recording reaches the device call the job made
        (a job the recording never reached never runs)."""
        with self._lock:
            self._jobs[name] = fn

    def job_alive(self, name: str) -> bool:
        """Whether the job is still waiting for its recorded place."""
        with self._lock:
            return name in self._jobs

    def _next_is_taken(self, method: str) -> bool:
        """Whether the next record is ``controller.method``: the live tick took a result here
        (:meth:`StreamWriter.taken`)."""
        with self._lock:
            return (self.pos < len(self.records)
                    and (self.records[self.pos]["d"], self.records[self.pos]["m"])
                    == ("controller", method))

    def taken(self, method: str, take):
        """What the live tick took here (a background job's result): the recorded one where
        the recording has it next, else None (``take()``, what the replayed job left, is
        cleared when the recorded one is given). Decisions: :meth:`decision`."""
        if not self._next_is_taken(method):
            return None
        take()
        return self.call("controller", method)

    def commands(self, drain) -> list:
        """The operator commands recorded for this tick, then any given now (``drain()``: a
        stop asked for while the replay runs, e.g. Ctrl-C)."""
        return [*self.call("controller", "commands"), *drain()]

    def staged(self, take) -> dict | None:
        """The policy switch the recording applied at this task boundary (``take`` unused:
        a replay switches as recorded)."""
        return self.call("controller", "staged")

    def decision(self, planner):
        """The decision at the tick the recording took one (waiting for ``planner``'s pending
        one, which must choose the recorded box), else None (``planner``'s result, if ready,
        is held for a later tick); a policy error recorded here is raised again."""
        if not self._next_is_taken("decision"):
            return None
        rec = self.call("controller", "decision")
        line = self.records[self.pos - 1]["line"]
        if not planner.pending:
            raise self._diverge(f"{self.path}: line {line}: the recording takes a decision "
                                f"(box {rec['action']}) where the controller asked for none")
        d = planner.wait()
        if d is not None and d.action != rec["action"]:
            raise self._diverge(f"{self.path}: line {line}: the policy chose box {d.action} "
                                f"where the recording has box {rec['action']}")
        return d

    def decision_context(self, ctx):
        """``ctx`` with the rollout count of the next decision the recording took, for an
        anytime policy to run instead of its time budget (None: the decision had none)."""
        with self._lock:
            for rec in self.records[self.pos:]:
                if (rec["d"], rec["m"]) != ("controller", "decision"):
                    continue
                if "r" in rec:
                    n = rec["r"]["info"].get("rollouts")
                    ctx.budget_rollouts = n if isinstance(n, int) and n > 0 else None
                break
        return ctx

    def _diverge(self, message: str) -> StreamDivergence:
        with self._lock:
            if self.diverged is None:
                self.diverged = message
        return StreamDivergence(message)

    def devices(self) -> tuple[Clock, Robot, HumanTracker, ButtonSource]:
        """Clock, robot, tracker and buttons that answer from the recording."""
        return (_ReplayClock(self), _ReplayRobot(self), _ReplayTracker(self),
                _ReplayButtons(self))


def _recorded_error(name: str, text: str, kind: str) -> Exception:
    """The exception a recorded call raised, as near as can be rebuilt: the driver classes of
    :data:`ERRORS` as themselves, other device errors as a DeviceError subclass of the same
    name (the controller tells them apart by base class, and writes the name into events),
    anything else as :class:`RecordedError`."""
    if name in ERRORS:
        return ERRORS[name](text)
    if kind == "device":
        return type(name, (DeviceError,), {"__module__": __name__})(text)
    return RecordedError(f"{name}: {text}")


def _same_args(a: list, b: list) -> bool:
    if len(a) != len(b):
        return False
    return all(np.allclose(np.asarray(x, dtype=float), np.asarray(y, dtype=float),
                           rtol=0.0, atol=1e-9) if np.shape(x) == np.shape(y) else False
               for x, y in zip(a, b, strict=True))


def _show(device: str, method: str, args: list) -> str:
    inner = ", ".join(json.dumps(np.round(np.asarray(a, dtype=float), 4).tolist()) for a in args)
    return f"{device}.{method}({inner})"


class _ReplayDevice(FlagConnection):
    def __init__(self, replay: StreamReplay) -> None:
        self.replay = replay
        self._connected = False


class _ReplayClock(Clock):
    def __init__(self, replay: StreamReplay) -> None:
        self.replay = replay

    def now_s(self) -> float:
        return self.replay.call("clock", "now_s")

    def sleep_until(self, t_s: float) -> None:
        pass  # the recorded clock says what time it is next


class _ReplayRobot(_ReplayDevice, Robot):
    name = "robot"

    def __init__(self, replay: StreamReplay) -> None:
        super().__init__(replay)
        meta = replay.meta
        self.name = meta.get("robot", "robot")
        self.cfg = SimpleNamespace(reconnect=bool(meta.get("robot_reconnects_itself", False)))
        for m in meta.get("robot_extras", []):
            if m in ROBOT_EXTRAS:
                setattr(self, m, self._method(m))

    def _method(self, m: str):
        def call(*args, **kwargs):
            return self.replay.call("robot", m, _flat(args, kwargs))
        return call

    def connect(self) -> None:
        self.replay.call("robot", "connect")
        self._connected = True

    def read_latest(self) -> RobotState:
        return self.replay.call("robot", "read_latest")

    def move_l(self, pose: Sequence[float], speed_mps: float, accel_mps2: float) -> None:
        self.replay.call("robot", "move_l", (pose, speed_mps, accel_mps2))

    def move_j(self, q_rad: Sequence[float], speed_radps: float, accel_radps2: float) -> None:
        self.replay.call("robot", "move_j", (q_rad, speed_radps, accel_radps2))

    def motion_status(self) -> MotionStatus:
        return self.replay.call("robot", "motion_status")

    def stop(self) -> None:
        self.replay.call("robot", "stop")


class _ReplayTracker(_ReplayDevice, HumanTracker):
    name = "human_tracker"

    def read_latest(self) -> HumanEstimate:
        return self.replay.call("tracker", "read_latest")


class _ReplayButtons(_ReplayDevice, ButtonSource):
    name = "buttons"

    def poll(self) -> list[ButtonEvent]:
        return self.replay.call("buttons", "poll")
