"""Replaying a session: :class:`StreamReplay` reads the calls of a session file back (in their
recorded order, validated one by one) and gives out replay devices that implement the same
:mod:`drivers.base` interfaces, so the controller runs on a recording exactly as it ran on the
devices (see :mod:`drivers.streams` for the rules). Nothing here imports ``runtime``.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace

from drivers.base import (
    ButtonEvent,
    ButtonSource,
    Clock,
    DeviceError,
    DeviceNotConnectedError,
    FlagConnection,
    HumanEstimate,
    HumanTracker,
    MotionStatus,
    Robot,
    RobotState,
)
from drivers.streams.codec import (
    CALLS,
    JOB_CALLS,
    ROBOT_EXTRAS,
    _args,
    _flat,
    _same_args,
    _show,
)
from drivers.streams.errors import RecordedError, StreamDivergence, StreamEnd, StreamError
from drivers.streams.mcapfile import CALL_PREFIX, FILE, read_manifest, read_session, resolve

LEGACY_FILE = "streams.jsonl"
ERRORS = {"DeviceError": DeviceError, "DeviceNotConnectedError": DeviceNotConnectedError}


def _refuse_legacy(path: Path) -> None:
    d = path.parent if path.suffix == ".mcap" else path
    legacy = d / LEGACY_FILE
    if not resolve(path).is_file() and legacy.is_file():
        raise StreamError(legacy, 0, "format", "a JSON-lines stream recording (version 2, "
                          "before sessions were MCAP files): convert it with `hrc-cell streams "
                          f"{d} --convert`, then replay {d / FILE}")


def read_meta(directory: str | Path) -> dict:
    """The manifest of a session (the session file, or its directory), from its first
    records only."""
    _refuse_legacy(Path(directory))
    return read_manifest(directory)


def check_camera(path: Path, meta: dict) -> Path | None:
    """The camera recording the manifest names (beside the session file), which must be
    there; None for a session without one."""
    cam = meta.get("camera")
    if not cam:
        return None
    name = cam.get("file") if isinstance(cam, dict) else None
    if not isinstance(name, str) or not name:
        raise StreamError(path, 0, "manifest.camera.file", "expected the camera recording's "
                          "file name")
    f = path.parent / name
    if not f.is_file():
        raise StreamError(path, 0, "manifest.camera.file", f"the camera recording {name!r} is "
                          f"missing: it belongs beside the session file, at {f}")
    return f


def _camera_summary(path: Path, meta: dict) -> dict | None:
    cam = meta.get("camera")
    if not isinstance(cam, dict) or not cam.get("file"):
        return None
    f = path.parent / str(cam["file"])
    return {"file": str(f), "present": f.is_file(), "bytes": cam.get("bytes")}


class StreamReplay:
    """A session read back (the calls validated one by one; a chunk cut by a crash while
    writing is set aside and said in ``partial_tail``), and its replay devices."""

    replaying = True

    def __init__(self, directory: str | Path, *, check_files: bool = True) -> None:
        _refuse_legacy(Path(directory))
        self.path = resolve(directory)
        content = read_session(self.path, lambda t: t.startswith(CALL_PREFIX))
        self.partial_tail: str | None = content.partial_tail
        self.complete = content.complete
        self.meta: dict = content.manifest
        self.camera = check_camera(self.path, self.meta) if check_files else None
        self.records: list[dict] = []
        calls = sorted(content.messages, key=lambda m: m.sequence)
        for n, m in enumerate(calls, start=1):
            if m.sequence != n:
                raise StreamError(self.path, n, "sequence", f"call {m.sequence} where call {n} "
                                  "was expected (calls missing or out of order)")
            self.records.append(self._parse(n, m.topic, m.data))
        self.pos = 0
        self.diverged: str | None = None  # the first divergence; later calls repeat it
        self._lock = threading.Lock()
        self._jobs: dict = {}  # background jobs waiting for their recorded place
        self.shadow = False  # set by a shadow replay: decisions come from the recording

    def _parse(self, n: int, topic: str, data: bytes) -> dict:
        d, _, m = topic[len(CALL_PREFIX):].partition(".")
        key = (d, m)
        if key not in CALLS:
            raise StreamError(self.path, n, "channel", f"unknown call {topic}")
        try:
            rec = json.loads(data)
        except ValueError as e:
            raise StreamError(self.path, n, "(message)", f"not JSON: {e}") from None
        if not isinstance(rec, dict):
            raise StreamError(self.path, n, "(message)", "expected a JSON object")
        rec["d"], rec["m"] = d, m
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
                raise StreamError(self.path, n, "r", f"malformed {d}.{m} result: "
                                  f"{e!r}") from None
        rec["line"] = n
        return rec

    def summary(self) -> dict:
        """What the recording holds (``hrc-cell streams``): its meta, the span of the clock,
        the number of calls of each kind, the errors, the operator commands, the policy
        switches and the decisions taken, each with its number in the recording (``seq``)."""
        clock = [r["r"] for r in self.records if r["d"] == "clock" and "r" in r]
        kinds: dict[str, int] = {}
        for r in self.records:
            key = f"{r['d']}.{r['m']}"
            kinds[key] = kinds.get(key, 0) + 1
        return {
            "path": str(self.path), "meta": self.meta, "calls": len(self.records),
            "partial_tail": self.partial_tail, "complete": self.complete,
            "camera": _camera_summary(self.path, self.meta),
            "clock_s": None if not clock else [round(clock[0], 3), round(clock[-1], 3)],
            "duration_s": None if not clock else round(clock[-1] - clock[0], 3),
            "calls_by_kind": dict(sorted(kinds.items())),
            "errors": [{"seq": r["line"], "call": f"{r['d']}.{r['m']}", "error": r["e"][0],
                        "text": r["e"][1]} for r in self.records if "e" in r],
            "commands": [{"seq": r["line"], "commands": [c[0] for c in r["r"]]}
                         for r in self.records if r["d"] == "controller"
                         and r["m"] == "commands" and r.get("r")],
            "policy_switches": [{"seq": r["line"], **r["r"]} for r in self.records
                                if r["d"] == "controller" and r["m"] == "staged" and r.get("r")],
            "decisions": [{"seq": r["line"], "box": r["r"]["action"], **r["r"]["info"]}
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
                self.diverged = (f"{self.path}: call {rec['line']}: the controller called "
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
            raise self._diverge(f"{self.path}: call {line}: the recording takes a decision "
                                f"(box {rec['action']}) where the controller asked for none")
        d = planner.wait()
        if d is not None and d.action != rec["action"]:
            raise self._diverge(f"{self.path}: call {line}: the policy chose box {d.action} "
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
                    if self.shadow:  # the shadow policy returns the recorded box
                        ctx.recorded_decision = dict(rec["r"], seq=rec["line"])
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
