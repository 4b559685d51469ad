"""The one status snapshot the live views read (the web page, the Foxglove server, the session
file's derived channels): the controller's snapshot, plus the cell's layout and the recent
decisions and model checks. Neither view reaches into the controller: they read
:meth:`StatusFeed.snapshot` (any thread) or are handed it after each tick
(:meth:`StatusFeed.after_tick`, the loop's thread).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

from runtime.config import CellConfig

#: the event kinds the views show besides the snapshot
VIEW_EVENTS = ("decision", "model_check")


def safety_distances_m(cfg: CellConfig) -> list[float]:
    """The distances at which the cell's safety system slows the robot, for display only
    (the staircase's thresholds, or the speed-and-separation function's stop and full-speed
    distances); the scheduler and the learner never see them."""
    sf = cfg.safety
    if sf.kind == "staircase":
        return [round(float(d) * sf.inflation, 4) for d in sf.thresholds_m]
    return [round(float(sf.d_stop_m), 4), round(float(sf.d_full_m), 4)]


def cell_layout(cfg: CellConfig) -> dict:
    """What the views draw that does not move (metres, robot base frame)."""
    r = cfg.robot
    return {
        "frame": "base", "robot_base_m": [0.0, 0.0, 0.0],
        "pick_m": [float(v) for v in r.pick_position_m],
        "home_m": [float(v) for v in r.home_position_m],
        "boxes": [{"name": b.name, "position_m": [float(v) for v in b.position_m],
                   "capacity": int(b.capacity)} for b in r.boxes],
        "areas": [{"name": a.name, "position_m": [float(v) for v in a.position_m]}
                  for a in cfg.human.areas],
        "safety_distances_m": safety_distances_m(cfg),
    }


class StatusFeed:
    """The controller's snapshot with ``layout``, ``decisions`` (the recent decision events,
    numbered: ``seq``) and ``model_checks``; ``sinks`` are handed the snapshot and the view
    events of each tick by :meth:`after_tick`."""

    def __init__(self, controller, keep: int = 20) -> None:
        self.controller = controller
        self.layout = cell_layout(controller.cfg)
        self._lock = threading.Lock()
        self._seq = 0
        self._recent: deque[dict] = deque(maxlen=keep)
        self._pending: list[dict] = []
        self.sinks: list[Callable[[dict, list[dict]], None]] = []
        controller.event_listeners.append(self._on_event)

    def _on_event(self, rec: dict) -> None:
        if rec["kind"] not in VIEW_EVENTS:
            return
        with self._lock:
            self._seq += 1
            rec = {**rec, "seq": self._seq}
            self._recent.append(rec)
            if self.sinks:
                self._pending.append(rec)

    def events_since(self, seq: int) -> list[dict]:
        """The decision and model check events numbered above ``seq`` (the last ``keep``)."""
        with self._lock:
            return [e for e in self._recent if e["seq"] > seq]

    def snapshot(self, history: bool = True) -> dict:
        snap = self.controller.snapshot(history=history)
        snap["layout"] = self.layout
        with self._lock:
            recent = list(self._recent)
        snap["decisions"] = [e for e in recent if e["kind"] == "decision"][-5:]
        snap["event_seq"] = self._seq
        return snap

    def after_tick(self) -> None:
        """Hand the sinks the snapshot after this tick and the tick's events (loop thread)."""
        if not self.sinks:
            return
        with self._lock:
            events, self._pending = self._pending, []
        snap = self.controller.snapshot(history=False)
        for sink in self.sinks:
            sink(snap, events)
