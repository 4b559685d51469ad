"""How the real-time controller keeps up: tick timing, the human estimate's age, overload.

:class:`TickTiming` is fed by three hooks (the loop says when a tick was due, the tick says
when it starts and ends, ``_watch_human`` hands over the estimate it read) and keeps, with
bounded memory however long the shift:

- ``tick_overrun_ms``: how late each tick started against its schedule (the loop's
  ``anchor + k * dt``; a tick that starts more than a tick late restarts the schedule, and its
  lateness is counted against the old one);
- ``tick_ms``: how long each tick took (wall clock, ``time.perf_counter``);
- ``tick_period_ms`` (from one tick's start to the next), ``tick_shift_ms`` (how far a tick
  started from the plain schedule, as the phase lock moves it: its offset, its wait and its
  lateness) and ``phase_wait_ms`` (how long a phase-locked tick waited for its frame's
  estimate, :mod:`runtime.controller.phase`); with the phase lock a tick's lateness is
  measured against its planned start after that wait;
- ``x_h_age_ms``: at each 10 Hz sample, the age of the newest human estimate the controller
  had, from the camera frame's time (``HumanEstimate.t_s``: when the frame reached the PC),
  whatever its status: the freshness of perception, also when it is too old to be used;
- the perception's own figures (frames processed and arrived, the pose network's time, its
  CPU per frame when it runs in a worker process) and the RTDE packages the robot driver
  received, for the status and the run's summary.

**Overload warnings** (what the operator sees when the PC cannot keep up): on the status line
and the web page, and recorded as ``warning`` / ``warning_cleared`` events like every other
warning (``ctl._warn``):

- ``overload_perception``: the tracker is delivering (a new frame within the last
  ``DELIVERING_S``) but in at least ``HUMAN_BAD`` of the last ``HUMAN_WINDOW`` samples its
  newest estimate was older than the scheduler accepts (``[scheduler] stale_human_s``), so
  decisions fall back to the operation's goal because the PC is slow, not because the
  camera is gone or nobody is there (those have their own ``human`` warning);
- ``overload_ticks``: at least ``TICK_BAD`` of the last ``TICK_WINDOW`` ticks started more
  than ``LATE_S`` late.

Each clears when its whole window is clean again. Both are judged on the backend's clock
only (the tick's ``now`` against its due time, the estimate's ``t_s``), never on a wall-clock
duration, so that a replayed recording raises them at the same ticks; only a real-time
backend raises them.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

LATE_S = 0.05  # a tick that starts later than this (half a 10 Hz tick) is late
TICK_WINDOW, TICK_BAD = 50, 5
HUMAN_WINDOW, HUMAN_BAD = 10, 3
DELIVERING_S = 5.0


class Histogram:
    """Counts in fixed bins (``step_ms`` wide up to ``max_ms``, then one overflow bin): p50 /
    p99 to a bin's width over any number of values, in constant memory."""

    def __init__(self, step_ms: float = 0.1, max_ms: float = 5000.0) -> None:
        self.step = step_ms
        self.counts = np.zeros(int(max_ms / step_ms) + 1, np.int64)
        self.n = 0
        self.max = 0.0
        self.sum = 0.0

    def add(self, ms: float) -> None:
        ms = max(0.0, float(ms))
        self.counts[min(len(self.counts) - 1, int(ms / self.step))] += 1
        self.n += 1
        self.sum += ms
        self.max = max(self.max, ms)

    def pct(self, q: float) -> float | None:
        if self.n == 0:
            return None
        k = int(np.searchsorted(np.cumsum(self.counts), q / 100.0 * self.n, side="left"))
        if k >= len(self.counts) - 1:
            return round(self.max, 2)
        return round(min(self.max, (k + 1) * self.step), 2)  # the bin's upper edge

    def min(self) -> float | None:
        """The lowest value, to a bin's width (its lower edge)."""
        if self.n == 0:
            return None
        return round(float(np.flatnonzero(self.counts)[0]) * self.step, 2)

    def summary(self) -> dict:
        return {"p50": self.pct(50), "p99": self.pct(99), "max": round(self.max, 2),
                "mean": None if not self.n else round(self.sum / self.n, 3), "n": self.n}


def _inner(dev: Any) -> Any:
    """A device under its stream-recording tap (drivers.streams), if tapped."""
    return getattr(dev, "inner", dev)


class TickTiming:
    def __init__(self, realtime: bool, stale_human_s: float) -> None:
        self.realtime = realtime
        self.accept_s = float(stale_human_s)
        self.due_s: float | None = None  # set by the loop before each tick
        self.grid_s: float | None = None  # ... the plain schedule's time for it
        self.waited_s = 0.0  # ... and how long it waited for the estimate (phase lock)
        self.phase_lock: Any = None  # the loop's runtime.controller.phase.PhaseLock, if any
        self.period_ms = Histogram()
        self.shift_ms = Histogram()
        self.wait_ms = Histogram()
        self._last_start: float | None = None
        self.tick_ms = Histogram()
        self.late_ms = Histogram()
        self.age_ms = Histogram(step_ms=1.0, max_ms=60_000.0)
        self.late_ticks = 0  # ticks that started more than LATE_S late
        self._late: deque[float] = deque(maxlen=TICK_WINDOW)
        self._ages: deque[float] = deque(maxlen=HUMAN_WINDOW)
        self._est: Any = None
        self._last_fn: int | None = None
        self._fn_changed_s: float | None = None
        self._t0 = 0.0
        self._now = 0.0
        self._samples = 0

    # ------------------------------------------------------------------ hooks
    def start(self, now: float) -> None:
        self._t0 = time.perf_counter()
        self._now = now
        if self.due_s is not None:
            late = max(0.0, now - self.due_s)
            self.late_ms.add(late * 1000.0)
            self._late.append(late)
            if late > LATE_S:
                self.late_ticks += 1
            self.due_s = None
        if self._last_start is not None:
            self.period_ms.add((now - self._last_start) * 1000.0)
        self._last_start = now
        if self.grid_s is not None:
            self.shift_ms.add(abs(now - self.grid_s) * 1000.0)
            if self.phase_lock is not None:
                self.wait_ms.add(self.waited_s * 1000.0)
            self.grid_s = None

    def human(self, est: Any, now: float) -> None:
        self._est = est
        if est is not None and est.frame_index >= 0 and est.frame_index != self._last_fn:
            self._last_fn = est.frame_index
            self._fn_changed_s = now

    def end(self, ctl: Any) -> None:
        self.tick_ms.add((time.perf_counter() - self._t0) * 1000.0)
        est = self._est
        if ctl.samples != self._samples:  # this tick recorded a 10 Hz sample
            self._samples = ctl.samples
            if est is not None and est.frame_index >= 0:
                age = max(0.0, self._now - est.t_s)
                self.age_ms.add(age * 1000.0)
                self._ages.append(age)
        if self.realtime:
            self._check(ctl)

    # ------------------------------------------------------------------ warnings
    def _check(self, ctl: Any) -> None:
        late = [v for v in self._late if v > LATE_S]
        if len(late) >= TICK_BAD:
            ctl._warn("overload_ticks", f"the PC cannot keep up: {len(late)} of the last "
                      f"{len(self._late)} ticks started late (up to {max(late) * 1000:.0f} "
                      f"ms, tick {ctl.tick_s * 1000:.0f} ms)")
        elif not late and "overload_ticks" in ctl.warnings:
            ctl._warn("overload_ticks", None)
        delivering = (self._fn_changed_s is not None
                      and self._now - self._fn_changed_s <= DELIVERING_S)
        old = [a for a in self._ages if a > self.accept_s]
        if delivering and len(old) >= HUMAN_BAD:
            ctl._warn("overload_perception", f"the PC cannot keep up: the human estimate is "
                      f"{max(old):.2f} s old when used (the scheduler accepts "
                      f"{self.accept_s:.2f} s), decisions fall back to the operation's goal")
        elif not old and "overload_perception" in ctl.warnings:
            ctl._warn("overload_perception", None)

    # ------------------------------------------------------------------ figures
    def perception(self, ctl: Any) -> dict | None:
        perf = getattr(_inner(ctl.tracker), "perf", None)
        return perf() if perf is not None else None

    def status(self, ctl: Any) -> dict:
        """Small and JSON-ready, for the status the HMI reads."""
        p = self.perception(ctl) or {}
        robot = _inner(ctl.robot)
        return {"tick_ms_p99": self.tick_ms.pct(99), "tick_late_ms_p99": self.late_ms.pct(99),
                "late_ticks": self.late_ticks, "x_h_age_ms_p50": self.age_ms.pct(50),
                "x_h_age_ms_p99": self.age_ms.pct(99),
                "frames_processed": p.get("frames_processed"),
                "frames_arrived": p.get("frames_arrived"),
                "pose_ms_p50": p.get("pose_ms_p50"),
                "perception_cpu_ms_per_frame": p.get("cpu_ms_per_frame"),
                "perception_pid": p.get("pid"), "frame_index": self._last_fn,
                "camera_recoveries": p.get("camera_recoveries"),  # reopens that gave frames
                "rtde_packages": getattr(robot, "packages_received", None),
                "cpu": None if (w := getattr(ctl, "cpu_watch", None)) is None else w.status(),
                "phase_lock": self.phase_lock is not None,
                "phase_offset_ms": (None if self.phase_lock is None
                                    else round(self.phase_lock.offset_s * 1000.0, 2))}

    def phase(self) -> dict | None:
        """The phase lock's figures, None without it."""
        if self.phase_lock is None:
            return None
        return {**self.phase_lock.figures(), "wait_ms": self.wait_ms.summary()}

    def summary(self, ctl: Any) -> dict:
        """The run's figures (``hrc-cell run --summary-json``)."""
        return {"tick_overrun_ms": self.late_ms.summary(), "tick_ms": self.tick_ms.summary(),
                "tick_period_ms": {**self.period_ms.summary(), "p1": self.period_ms.pct(1),
                                   "min": self.period_ms.min()},
                "tick_shift_ms": self.shift_ms.summary(), "phase_lock": self.phase(),
                "x_h_age_ms": self.age_ms.summary(), "late_ticks": self.late_ticks,
                "late_s": LATE_S, "perception": self.perception(ctl),
                "rtde_packages": getattr(_inner(ctl.robot), "packages_received", None)}
