"""Merge several button sources into one, with bounce suppression across sources.

A mechanical button bounces (several edges within a few milliseconds), a web page can be
double-clicked, and the same physical press may arrive from two sources. ``EventDebouncer``
accepts a press of a button only if no press of the *same* button was accepted within
``min_interval_s`` before it; presses of different buttons never suppress each other.
"""

from __future__ import annotations

from drivers.base import ButtonEvent, ButtonSource


class EventDebouncer:
    """Drops repeated presses of the same button closer than ``min_interval_s`` in time.

    Unlike :class:`drivers.base.Debouncer`, which works on sampled levels, this works on press
    events (edges), so it also suppresses a bounce that a source has already turned into
    separate events. ``rejected`` counts the presses dropped (for diagnostics)."""

    def __init__(self, min_interval_s: float = 0.3) -> None:
        if min_interval_s < 0:
            raise ValueError(f"min_interval_s must be >= 0, got {min_interval_s}")
        self.min_interval_s = float(min_interval_s)
        self._last: dict[str, float] = {}
        self.rejected = 0

    def accept(self, ev: ButtonEvent) -> bool:
        last = self._last.get(ev.button)
        if last is not None and ev.t_s - last < self.min_interval_s:
            self.rejected += 1
            return False
        self._last[ev.button] = ev.t_s
        return True


class CombinedButtons(ButtonSource):
    """Polls every source, returns the accepted presses oldest first."""

    name = "buttons"

    def __init__(self, sources: list[ButtonSource], min_interval_s: float = 0.3) -> None:
        self.sources = list(sources)
        self.debouncer = EventDebouncer(min_interval_s)
        self._connected = False

    def add(self, source: ButtonSource) -> None:
        self.sources.append(source)
        if self._connected and not source.is_connected:
            source.connect()

    def connect(self) -> None:
        for s in self.sources:
            if not s.is_connected:
                s.connect()
        self._connected = True

    def disconnect(self) -> None:
        for s in self.sources:
            if s.is_connected:
                s.disconnect()
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def poll(self) -> list[ButtonEvent]:
        events: list[ButtonEvent] = []
        for s in self.sources:
            events.extend(s.poll())
        if len(events) > 1:
            events.sort(key=lambda e: e.t_s)
        return [e for e in events if self.debouncer.accept(e)]
