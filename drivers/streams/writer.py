"""Recording a session: :class:`StreamWriter` writes every device call the controller makes
(and what it takes from work done off the tick) into the session file, and :func:`tap` wraps a
backend's devices so that they do. The channels people look at (scene, state, decision, model
check) are derived on the writer's thread from the snapshots :meth:`StreamWriter.view` is
handed (:mod:`drivers.streams.views`). Nothing here imports ``runtime``.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path

from drivers.base import (
    ButtonEvent,
    ButtonSource,
    Clock,
    DeviceError,
    HumanEstimate,
    HumanTracker,
    MotionStatus,
    Robot,
    RobotState,
)
from drivers.streams.codec import CALLS, ROBOT_EXTRAS, _args, _flat
from drivers.streams.mcapfile import CALL_PREFIX, FILE, ChannelSpec, SessionSink
from drivers.streams.schemas import call_schema, encoded

#: a chunk is written when it holds this many bytes of messages, or after FLUSH_S seconds
CHUNK_BYTES = 1024 * 1024
FLUSH_S = 30.0


def call_specs() -> dict[str, ChannelSpec]:
    """The channel of every recorded call kind."""
    return {f"{CALL_PREFIX}{d}.{m}": ChannelSpec(f"hrc_cell.call.{d}.{m}", "jsonschema",
                                                 encoded(call_schema(d, m)), "json")
            for d, m in CALLS}


class StreamWriter:
    """Records a session into ``DIR/session.mcap`` (a new file: an existing one is refused, so
    a recording is never overwritten); thread-safe. ``meta``: the session's manifest (see
    :mod:`drivers.streams`), written first. ``views``: write the derived channels from the
    snapshots given to :meth:`view` (default on)."""

    replaying = False

    def __init__(self, directory: str | Path, meta: dict, *, views: bool = True,
                 chunk_bytes: int | None = None, flush_s: float | None = None,
                 sync_s: float | None = None) -> None:
        from drivers.streams.views import ViewChannels, view_specs

        self.path = Path(directory) / FILE
        self.meta = meta
        specs = call_specs()
        self._views = ViewChannels(meta.get("layout") or {}) if views else None
        if views:
            specs.update(view_specs())
        self.sink = SessionSink(self.path, meta, specs, start_ns=meta.get("start_time_ns"),
                                chunk_bytes=CHUNK_BYTES if chunk_bytes is None else chunk_bytes,
                                flush_s=FLUSH_S if flush_s is None else flush_s,
                                sync_s=sync_s)
        self._lock = threading.Lock()
        self._batch: list[tuple] = []
        self._seq = 0
        self._clock_s: float | None = None
        self._topics = {k: f"{CALL_PREFIX}{k[0]}.{k[1]}" for k in CALLS}

    def _write(self, device: str, method: str, rec: dict) -> None:
        # kept here until the tick is over (view() hands them over in one go): waking the
        # writer's thread at every call would make the tick wait for the GIL and for a core
        with self._lock:
            self._seq += 1
            self._batch.append((self._topics[(device, method)], rec, self._clock_s,
                                self._seq))
            if len(self._batch) >= 256:  # no views handed (a loop of one's own): go anyway
                self._push()

    def _push(self) -> None:
        batch, self._batch = self._batch, []
        if batch:
            self.sink.put_many(batch)

    @property
    def calls(self) -> int:
        return self._seq

    def call(self, device: str, method: str, fn, args: Sequence = ()):
        """Run ``fn()`` and record the call, its result or the exception it raised."""
        enc = CALLS[(device, method)][0]
        rec: dict = {"a": _args(args)}
        try:
            out = fn()
        except Exception as e:
            kind = "device" if isinstance(e, DeviceError) else "other"
            self._write(device, method, {**rec, "e": [type(e).__name__, str(e), kind]})
            raise
        if device == "clock":
            self._clock_s = float(out)
        self._write(device, method, {**rec, "r": enc(out)})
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

    def view(self, snapshot: dict, events: Sequence[dict] = ()) -> None:
        """The controller's status snapshot after a tick (and the decision / model check events
        of that tick): the writer's thread derives the scene, state, decision and model check
        messages from it (at most 10 Hz of cell time for the scene and state)."""
        with self._lock:
            self._push()
        if self._views is not None:
            self.sink.put_derived(self._views.messages, (snapshot, list(events)))

    def close(self) -> None:
        with self._lock:
            self._push()
        self.sink.close()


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


def tap(clock: Clock, robot: Robot, tracker: HumanTracker, buttons: ButtonSource,
        writer: StreamWriter) -> tuple[Clock, Robot, HumanTracker, ButtonSource]:
    """The same devices, each call also written to ``writer`` (whose ``meta`` should hold
    :func:`robot_meta`)."""
    return (_TapClock(clock, writer), _TapRobot(robot, writer), _TapTracker(tracker, writer),
            _TapButtons(buttons, writer))


