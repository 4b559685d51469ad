"""Checks a recording against the controller's own transition log: how many 10 Hz samples a
run *should* have written, computed from the ``transition`` events alone (independently of
the code that writes samples). ``bench/soak.py`` and the tests compare it with the rows on
disk: equal means no sample was lost (or invented).

A sample is written on every tick spent in a recording state (at 10 Hz ticks), from the tick
that entered the state to the one before the tick that left it, so a span entered at ``t_a``
and left at ``t_b`` holds ``(t_b - t_a) / tick_s`` ticks, one sample each ``sample_every``.
"""

from __future__ import annotations

import math

from runtime.controller.machine import RECORDING_STATES


def recording_spans(events: list[dict], end_t_s: float | None = None) -> list[tuple[float, float]]:
    """(start, end) of every span in recording states, from the transition events."""
    spans: list[tuple[float, float]] = []
    start = None
    for e in events:
        if e.get("kind") != "transition":
            continue
        inside_before = e["from"] in RECORDING_STATES
        inside_after = e["to"] in RECORDING_STATES
        if not inside_before and inside_after:
            start = e["t_s"]
        elif inside_before and not inside_after and start is not None:
            spans.append((start, e["t_s"]))
            start = None
    if start is not None and end_t_s is not None:
        spans.append((start, end_t_s))
    return spans


def expected_samples(events: list[dict], tick_s: float, sample_every: int = 1,
                     end_t_s: float | None = None) -> int:
    n = 0
    for a, b in recording_spans(events, end_t_s):
        ticks = round((b - a) / tick_s)
        n += math.ceil(ticks / sample_every)
    return n
