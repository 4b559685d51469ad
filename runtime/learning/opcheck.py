"""Do the operator's operations still last as the model learnt? The operations check.

The slowdown model's check (runtime/learning/monitor.py) sees a change of the operator's
habits only through the slowdowns it causes, and on the busy paper-real those rise slowly:
bench/adaptation.py's habits change (operations half as long, always in the same order) was
alarmed 9-40 minutes after it. The operator's buttons say it at once: each operation's
duration (button to next button) is drawn, while the cell is the one the model learnt, from
the durations the model's :class:`~runtime.learning.opmodel.OperationModel` recorded.

Each ended operation gets a *surprise*: ``-ln(2 min(q, 1 - q))``, ``q`` the duration's
mid-rank in the operation's recorded durations (its empirical CDF), i.e. minus the log of
the two-sided tail probability. For durations drawn from the same distribution it is an
exponential variable of mean 1 (standard deviation 1). The check keeps the last ``window``
(20) surprises and calls the operations *changed* when their mean is above ``limit`` (2.5;
its standard error over 20 is ~0.22), and not any more below ``limit / 1.5``.

Measured (bench/adaptation.py's shifts, seeds 1 and 2, the 240 min model's durations, the
recorded button presses replayed through this check): without change the windowed mean
stayed at or below 1.63 / 1.49 before minute 60 and 1.79 / 1.67 over the 240 min shift, and
after the thresholds, areas or a box changed at most 1.81; the habits change crossed 2.5
0.9 / 1.3 minutes after it (4.4-5.9 from then on), onset found at minute 59.97 / 60.33 (the
change at 60). In the benchmark itself (four seeds): alarms 0.9-1.3 min after the habits
change, none in 240 min without change. An operation whose recorded durations are
fewer than ``MIN_DURATIONS`` is not checked; neither is the first operation after a run
boundary (its start is not known).
"""

from __future__ import annotations

from collections import deque

import numpy as np

MIN_DURATIONS = 10
MIN_SIDE = 3  # operations either side of the onset's split


def step_up_at(values, min_side: int) -> int | None:
    """The index of the first value after the split of ``values`` into a before and an after
    that best separates their means upwards (the least-squares change point of a step up, at
    least ``min_side`` values either side); None when no split has the after above the
    before. The model check's errors and this module's surprises both use it."""
    e = np.asarray(values, dtype=float)
    n = len(e)
    c = np.concatenate([[0.0], np.cumsum(e)])
    k = np.arange(min_side, n - min_side + 1)
    before, after = c[k] / k, (c[n] - c[k]) / (n - k)
    score = np.where(after > before, k * (n - k) / n * (after - before) ** 2, 0.0)
    if not (score > 0).any():
        return None
    return int(k[int(np.argmax(score))])


class OperationsCheck:
    def __init__(self, durations_s: list[np.ndarray], *, window: int = 20,
                 limit: float = 2.5) -> None:
        if window < 1 or limit <= 1.0:
            raise ValueError("need window >= 1 and limit > 1 (the mean surprise is 1)")
        self.durations = [np.sort(np.asarray(d, dtype=float)) for d in durations_s]
        self.window, self.limit = window, limit
        self.recent: deque[tuple[float, float]] = deque(maxlen=window)  # (start t_s, surprise)
        self.changed = False
        self._cur: tuple[int, float] | None = None  # (operation, start t_s)
        self._onset: float | None = None

    def surprise(self, op: int, duration_s: float) -> float | None:
        """The surprise of operation ``op`` lasting ``duration_s`` (None: too few recorded)."""
        if not 0 <= op < len(self.durations) or len(self.durations[op]) < MIN_DURATIONS:
            return None
        d = self.durations[op]
        n = len(d)
        q = (np.searchsorted(d, duration_s, "left") + np.searchsorted(d, duration_s, "right")
             ) / (2.0 * n)
        q = min(max(q, 0.5 / n), 1.0 - 0.5 / n)
        return float(-np.log(2.0 * min(q, 1.0 - q)))

    def press(self, t_s: float, op: int) -> float | None:
        """Operation ``op`` started at ``t_s`` (a button); returns the surprise of the one that
        ended, if it was checked."""
        out = None
        if self._cur is not None and op != self._cur[0]:
            prev, t0 = self._cur
            out = self.surprise(prev, t_s - t0)
            if out is not None:
                self.recent.append((t0, out))
                self._update()
        if self._cur is None or op != self._cur[0]:
            self._cur = (op, t_s)
        return out

    def new_run(self) -> None:
        """A run boundary: the operation in progress has no known start any more."""
        self._cur = None

    @property
    def mean(self) -> float | None:
        return float(np.mean([s for _, s in self.recent])) if self.recent else None

    def _update(self) -> None:
        m = self.mean
        if len(self.recent) < self.window or m is None:
            return
        if not self.changed and m > self.limit:
            self.changed = True
            self._onset = self._change_point()  # kept: the window moves on past the change
        elif self.changed and m < self.limit / 1.5:
            self.changed = False

    def onset_t_s(self) -> float | None:
        """Where the surprises went up, as found in the window when the check alarmed: the
        start of the first operation after the split into a before and an after that best
        separates their means (a step up, at least ``MIN_SIDE`` operations either side; least
        squares, as the errors' check); without an alarm, in the window as it is."""
        if self.changed and self._onset is not None:
            return self._onset
        return self._change_point()

    def _change_point(self) -> float | None:
        n = len(self.recent)
        if n == 0:
            return None
        i = step_up_at([v for _, v in self.recent], MIN_SIDE) if n >= 2 * MIN_SIDE else None
        return self.recent[0 if i is None else i][0]

    def status(self) -> dict:
        m = self.mean
        return {"window": len(self.recent), "mean_surprise": None if m is None else round(m, 3),
                "limit": self.limit, "changed": self.changed}
