"""The channels people look at, derived from what the controller shows: ``/cell/scene``
(:mod:`.scene`), ``/cell/state`` (:mod:`.state`), ``/cell/decision`` and
``/cell/model_check`` (:mod:`.decision`), ``/cell/cpu`` (:mod:`.cpu`, a new sample of the
CPU watch in a real-time session), ``/cell/trial`` (:mod:`.trial`, the field trial after each
of its tasks). :class:`ViewChannels` turns a status snapshot (and
the decision / model check events of the tick) into encoded messages, at most ``rate_hz`` of
cell time for the scene and the state; the session writer (on its thread) and the live
Foxglove server use it alike. Nothing here imports ``runtime``."""

from __future__ import annotations

import json
from collections.abc import Callable

from drivers.streams import cpu as _cpu
from drivers.streams import decision as _decision
from drivers.streams import scene as _scene
from drivers.streams import state as _state
from drivers.streams import trial as _trial
from drivers.streams.mcapfile import ChannelSpec
from drivers.streams.schemas import CPU, DECISION, MODEL_CHECK, STATE, TRIAL, encoded

VIEW_TOPICS = (_scene.TOPIC, _state.TOPIC, _decision.DECISION_TOPIC,
               _decision.MODEL_CHECK_TOPIC, _cpu.TOPIC, _trial.TOPIC)
FULL_SCENE_EVERY_S = 2.0  # the base, pick point and boxes: when they change, and this often


def view_specs() -> dict[str, ChannelSpec]:
    sch = _scene.schema()
    return {
        _scene.TOPIC: ChannelSpec(sch.name, sch.encoding, bytes(sch.data), "protobuf"),
        _state.TOPIC: ChannelSpec("hrc_cell.CellState", "jsonschema", encoded(STATE), "json"),
        _decision.DECISION_TOPIC: ChannelSpec("hrc_cell.Decision", "jsonschema",
                                              encoded(DECISION), "json"),
        _decision.MODEL_CHECK_TOPIC: ChannelSpec("hrc_cell.ModelCheck", "jsonschema",
                                                 encoded(MODEL_CHECK), "json"),
        _cpu.TOPIC: ChannelSpec("hrc_cell.Cpu", "jsonschema", encoded(CPU), "json"),
        _trial.TOPIC: ChannelSpec("hrc_cell.FieldTrial", "jsonschema", encoded(TRIAL), "json"),
    }


def _dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


class ViewChannels:
    """Snapshots in, ``(topic, bytes, t_s)`` messages out. ``layout``: the cell's layout;
    ``rate_hz``: at most that often in cell time (a recording), or, with ``every=True``, a
    scene and a state for every snapshot (a live server that polls at its own rate)."""

    def __init__(self, layout: dict, rate_hz: float = 10.0, every: bool = False) -> None:
        self.layout = layout
        self.every = every
        self.period_s = 1.0 / rate_hz
        self._next_t: float | None = None
        self._boxes_key: tuple | None = None
        self._full_at = -1e18
        self._cpu_sample: int | None = None
        self._trial_key: tuple | None = None

    def messages(self, item: tuple[dict, list[dict]],
                 stamp: Callable[[float], int]) -> list[tuple[str, bytes, float]]:
        snapshot, events = item
        t = float(snapshot.get("t_s") or 0.0)
        out = []
        for ev in events:
            ts = float(ev.get("t_s", t))
            if ev.get("kind") == "decision":
                out.append((_decision.DECISION_TOPIC,
                            _dumps(_decision.decision_message(ev, snapshot)), ts))
            elif ev.get("kind") == "model_check":
                out.append((_decision.MODEL_CHECK_TOPIC,
                            _dumps(_decision.model_check_message(ev)), ts))
        cpu = (snapshot.get("timing") or {}).get("cpu")
        if cpu and cpu.get("sample") != self._cpu_sample:  # each sample once
            self._cpu_sample = cpu.get("sample")
            out.append((_cpu.TOPIC, _dumps(_cpu.cpu_message(snapshot.get("t_s"), cpu)), t))
        ft = snapshot.get("field_trial")
        if ft and (self.every or _trial.trial_key(ft) != self._trial_key):  # after each task
            self._trial_key = _trial.trial_key(ft)
            out.append((_trial.TOPIC, _dumps(_trial.trial_message(snapshot.get("t_s"), ft)), t))
        if not self.every and self._next_t is not None and t < self._next_t - 1e-6:
            return out
        self._next_t = t + self.period_s
        key = (tuple((b["name"], b["fill"]) for b in snapshot.get("boxes") or []),
               _scene.chosen_box(snapshot))
        full = (key != self._boxes_key or abs(t - self._full_at) >= FULL_SCENE_EVERY_S - 1e-6
                or self.every)
        if full:
            self._boxes_key, self._full_at = key, t
        upd = _scene.scene_update(snapshot, self.layout, stamp(t), full=full)
        out.append((_scene.TOPIC, upd.encode(), t))
        out.append((_state.TOPIC, _dumps(_state.state_message(snapshot)), t))
        return out
