"""The 10 Hz tick phase-locked to the camera's frames (real-time loop only).

Why: the controller reads the human estimate once per tick. With a 30 fps camera and a tick
whose phase against the frames is arbitrary, the newest estimate at a tick is the processing
time plus anything up to a frame interval (33 ms) old, plus whatever margin the perception
keeps to be ready in time. Here the tick is moved so that it starts just after the estimate
from a frame is ready: frame arrival + processing latency (a high quantile of it) + a small
margin. The estimate the tick takes is then about one processing time old.

How (:class:`PhaseLock`, used by :func:`runtime.controller.loop.run_loop`):

- :func:`fit_frames` models the frames from the recent estimates the tracker delivered (frame
  number, the frame's arrival on the PC, when its estimate reached the controller): the frame
  period (least squares of arrival on frame number), the phase (the median arrival against
  that line: a late-scheduled frame does not move it), and the latency from a frame's nominal
  arrival to its estimate here (the ``quantile``, 0.9 by default);
- :func:`plan_tick`: the tick due at ``grid_s`` on the plain schedule (``anchor + k * dt``)
  starts at ``grid_s + offset``; the offset moves towards the nearest "estimate ready" time by
  at most ``max_step_s`` per tick (so a tick period stays within ``dt +- max_step_s``, never a
  skipped tick) and stays within ``+-max_offset_s`` of the plain schedule (so the period is
  ``dt`` on average: when a drifting camera clock pushes the target past the bound, the lock
  takes the frame one period on the other side, slewing there at the same rate; counted in
  ``slips``). The plan also names the frame the tick wants: the newest whose estimate is
  expected by the tick's start (plus ``wait_s``); the tracker is told to process the first
  frame that arrives after half a period before it (``plan_read``), as soon as it arrives;
- at the tick's due time, if that frame's estimate is not in yet, the loop waits for it up to
  ``wait_s`` (15 ms; the tracker's ``wait_estimate``) rather than run the tick with the
  previous tick's estimate, 100 ms older. The wait is bounded and the next tick is due on the
  schedule as before.

Only the real-time loop uses it, and only with a tracker that offers ``frame_timing``,
``plan_read`` and ``wait_estimate`` (the perception worker,
:class:`drivers.perception.worker.ProcessHumanTracker`). Its waits use the wall clock
(``time.monotonic``, the real backend's clock), never the controller's clock, so a recorded
session holds the same calls with or without it; a replay (whose tracker has none of those)
and the simulator run without it, unchanged. Station: ``[controller] phase_lock = true``
(default), ``phase_lock_wait_s = 0.015``, ``phase_lock_quantile = 0.9``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

MIN_SAMPLES = 6  # estimates needed before the frames are modelled
MIN_SPAN_FRAMES = 10  # ... spanning at least this many frame numbers
MAX_SAMPLE_AGE_S = 1.0  # a model whose newest estimate is older than this is not used
BREAK_PERIODS = 3.0  # frame numbers this many periods off the time between two estimates
_now = time.monotonic  # the wall clock the lock waits on (a test gives a virtual one)


@dataclass(frozen=True)
class PhaseLockConfig:
    margin_s: float = 0.002  # the tick starts this long after the expected ready time
    quantile: float = 0.9  # of the latency from a frame's arrival to its estimate here
    max_step_s: float = 0.004  # the tick's start moves at most this much per tick
    max_offset_s: float = 0.05  # ... and stays this close to the plain schedule
    wait_s: float = 0.015  # a tick waits at most this long for its frame's estimate


@dataclass(frozen=True)
class FrameModel:
    """Frames arrive at ``phase_s + k * period_s`` (the PC's monotonic clock); a frame's
    estimate reaches the controller ``latency_s`` after it arrived (a high quantile)."""

    period_s: float
    phase_s: float
    latency_s: float
    newest_s: float  # the newest estimate's arrival here (how fresh the model is)

    def ready_at(self, k: int, margin_s: float = 0.0) -> float:
        return self.phase_s + k * self.period_s + self.latency_s + margin_s


def fit_frames(samples: Sequence[tuple[int, float, float]], quantile: float = 0.9
               ) -> FrameModel | None:
    """The frame model from ``(frame number, frame arrival s, estimate here s)`` of recent
    estimates, oldest first; None when they are too few, span too few frames, or do not
    look like a camera (a period outside 4-240 fps). The samples after the last break of
    the frame clock count: a restart of the frame numbers (a reconnected camera), or frame
    numbers that moved more than ``BREAK_PERIODS`` periods away from what the time between
    two estimates allows (a looping recording's next pass, whose numbers go on but whose
    times do not follow them; a frame that reached the PC that much late). Before, a
    looping recording left the model on the old pass's clock until 30 estimates of the new
    one had come: about 25 ticks took the frame a tick old (x_h ~110 ms instead of ~40)."""
    start = 0
    for i in range(1, len(samples)):
        if samples[i][0] <= samples[i - 1][0]:
            start = i
    if len(samples) - start >= 3:
        a = np.asarray(samples[start:], dtype=np.float64)
        dn, dt = np.diff(a[:, 0]), np.diff(a[:, 1])
        per = float(np.median(dt / dn))
        if per > 0.0:
            broken = np.flatnonzero(np.abs(dt - dn * per) > BREAK_PERIODS * per)
            if len(broken):
                start += int(broken[-1]) + 1
    s = samples[start:]
    if len(s) < MIN_SAMPLES or s[-1][0] - s[0][0] < MIN_SPAN_FRAMES:
        return None
    a = np.asarray(s, dtype=np.float64)
    n = a[:, 0] - a[-1, 0]
    t = a[:, 1]
    nm, tm = n.mean(), t.mean()
    var = float(((n - nm) ** 2).sum())
    if var <= 0.0:
        return None
    period = float(((n - nm) * (t - tm)).sum() / var)
    if not 1.0 / 240.0 <= period <= 1.0 / 4.0:
        return None
    phase = float(np.median(t - period * n))  # nominal arrival of the newest sample's frame
    latency = float(np.quantile(a[:, 2] - (phase + period * n), quantile))
    return FrameModel(period, phase, latency, float(a[:, 2].max()))


@dataclass(frozen=True)
class TickPlan:
    due_s: float  # when the tick starts
    offset_s: float  # due_s - the plain schedule's time
    after_s: float | None  # the tick wants the estimate of the first frame arriving after this
    slipped: bool = False  # the target was taken one frame period over (the bound)


def plan_tick(grid_s: float, offset_s: float, model: FrameModel | None,
              cfg: PhaseLockConfig) -> TickPlan:
    """Where the tick due at ``grid_s`` on the plain schedule starts, and which frame it
    wants (module docstring). A pure function of its arguments."""
    if model is None:
        return TickPlan(grid_s + offset_s, offset_s, None)
    P = model.period_s
    d = grid_s + offset_s
    k = math.floor((d - model.ready_at(0, cfg.margin_s)) / P + 0.5)
    target = model.ready_at(k, cfg.margin_s)  # the ready time nearest d
    slipped = False
    if abs(target - grid_s) > cfg.max_offset_s:  # beyond the bound: the frame on the other side
        alt = target - P if target > grid_s else target + P
        if abs(alt - grid_s) <= cfg.max_offset_s:
            target, slipped = alt, True
    step = min(cfg.max_step_s, max(-cfg.max_step_s, target - d))
    off = min(cfg.max_offset_s, max(-cfg.max_offset_s, offset_s + step))
    due = grid_s + off
    # the newest frame whose estimate can be in by the start (or within the wait)
    j = math.floor((due + cfg.wait_s + 1e-9 - model.ready_at(0, cfg.margin_s)) / P)
    after = model.phase_s + j * P - 0.5 * P
    return TickPlan(due, off, after, slipped)


class PhaseLock:
    """State of the lock for one loop: the offset, and the figures (:meth:`figures`)."""

    def __init__(self, tracker: Any, cfg: PhaseLockConfig | None = None) -> None:
        self.tracker = tracker
        self.cfg = cfg or PhaseLockConfig()
        self.offset_s = 0.0
        self.model: FrameModel | None = None
        self.plans = self.locked = self.slips = self.waits = self.waits_timed_out = 0
        self.wait_s_total = 0.0

    @staticmethod
    def for_controller(controller: Any) -> PhaseLock | None:
        """The lock for a real-time loop whose tracker supports it and whose station has it
        on; else None (the plain schedule)."""
        if not bool(getattr(controller.backend, "realtime", False)):
            return None
        st = getattr(controller, "settings", None)
        if st is not None and not getattr(st, "phase_lock", True):
            return None
        tracker = getattr(controller.tracker, "inner", controller.tracker)  # a stream tap
        if not all(callable(getattr(tracker, m, None))
                   for m in ("frame_timing", "plan_read", "wait_estimate")):
            return None
        d = PhaseLockConfig()
        cfg = PhaseLockConfig(wait_s=float(getattr(st, "phase_lock_wait_s", d.wait_s)),
                              quantile=float(getattr(st, "phase_lock_quantile", d.quantile)))
        return PhaseLock(tracker, cfg)

    def plan(self, grid_s: float, now_s: float | None = None) -> TickPlan:
        """The plan for the tick due at ``grid_s``; tells the tracker which frame to
        process."""
        model = fit_frames(self.tracker.frame_timing(), self.cfg.quantile)
        now = _now() if now_s is None else now_s
        if model is not None and now - model.newest_s > MAX_SAMPLE_AGE_S:
            model = None  # no estimates lately (camera gone, worker stuck): plain schedule
        self.model = model
        p = plan_tick(grid_s, self.offset_s, model, self.cfg)
        self.offset_s = p.offset_s
        if p.after_s is not None:
            self.plans += 1
            self.slips += int(p.slipped)
            self.tracker.plan_read(p.due_s, p.after_s)
        return p

    def wait(self, p: TickPlan) -> float:
        """At the tick's start: wait (at most ``wait_s``) for the estimate it wants; the
        seconds waited."""
        if p.after_s is None or self.cfg.wait_s <= 0:
            return 0.0
        t0 = _now()
        ok = self.tracker.wait_estimate(p.after_s, p.due_s + self.cfg.wait_s)
        waited = max(0.0, _now() - t0)
        if waited > 1e-4:
            self.waits += 1
            self.wait_s_total += waited
        self.waits_timed_out += int(not ok)
        self.locked += int(ok)
        return waited

    def figures(self) -> dict:
        m = self.model
        return {"plans": self.plans, "estimate_in_time": self.locked, "waits": self.waits,
                "waits_timed_out": self.waits_timed_out,
                "wait_ms_mean": (round(1000.0 * self.wait_s_total / self.waits, 2)
                                 if self.waits else None),
                "slips": self.slips, "offset_ms": round(self.offset_s * 1000.0, 2),
                "frame_period_ms": None if m is None else round(m.period_s * 1000.0, 3),
                "latency_ms": None if m is None else round(m.latency_s * 1000.0, 2)}
