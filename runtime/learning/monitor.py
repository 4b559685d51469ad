"""Checking the slowdown model against the cell while it runs: does it still fit?

At every decision the controller asks the model for the mean s it predicts over its horizon
after the chosen box's place motion starts (the same features greedy uses: x_r, x_h, g_r of
the chosen box, g_h of the current operation), whatever policy made the decision; once the
horizon has passed, the mean s the cell actually ran at over those N+1 samples is known. The
squared difference is one *check*. The monitor keeps the last ``window`` checks and calls the
model *drifted* when their mean squared error is above ``ratio`` times the model's own test
MSE (from ``model.json``), once the window is full (``min_checks``); it stops being drifted
when the windowed MSE falls below ``ratio / 1.5`` times it again (hysteresis, so that one
check does not flap the warning).

Measured while choosing the defaults, on paper-real (the 240 min model of `make paper`,
greedy): over 200 tasks of the cell it was trained for (3 seeds, and the random policy), the
windowed MSE of 30 checks stayed at 0.2-1.9x the test MSE; with the staircase's thresholds
x1.5 or moved out to 1.0-2.2 m, 4.0-6.9x (windows of 20: up to 2.4x against from 3.4x). Hence
30 tasks and 3x, then. The packaged cells' own models predict the place's duration (below),
and on the busy paper-real's (180 min of data) the unchanged cell reached 3.96x (3 false
alarms in 600 tasks at 3x), the calm cell's 2.57x, where the same two changes gave 12-14x and
5.9-6.4x after a full window: hence 4.5x. `bench/model_check.py` repeats it per scenario.
The window is 60 checks (about 15 minutes of the busy cell): on the busy paper-real's 240 min
model in a shift (bench/adaptation.py, its events replayed through this check), windows of 30
reached 4.5x on the unchanged cell twice in 110 minutes (a few places of a busy operator held
5-11 s longer than predicted), windows of 60 at most 3.8x, while with the operator's areas
moved or the thresholds inflated they stood at 11-15x, found 3.7 minutes after the change;
`bench/model_check.py` with 60 checks: 0 false alarms in 600 tasks on both cells (at most
3.33x busy, 1.93x calm), the safety changes found 14 (busy) and 29-40 (calm) tasks after.
The ratio is 5x: over ten operator seeds of 4 hours each of the unchanged busy cell (the
adaptation benchmark's shift without change, its 240 min model), the 60-check window reached
at most 2.92-4.63x (one seed above 4.5x: a false alarm and a retraining); the changes reach
11-15x, the operator's habits 6-7x at their height. At 5x, `bench/model_check.py` finds the
safety changes 16-18 (busy) and 39-42 (calm) tasks after them, and the habits change is
alarmed 7.9-9.0 minutes after it (4.5x: 7.1).

This is the signal a cell that keeps learning needs (the safety configuration, the layout or
the way the operator works changed, so the model no longer predicts what happens): it is
reported (events, a warning on the HMI, the status) and, with a model registry, starts a
retraining (runtime/learning/learner.py). A window that a run boundary interrupts (a pause, a
stop) is dropped, as the learning targets never bridge one.

Beside the predictions' errors the monitor runs the **operations check**
(runtime/learning/opcheck.py: the operator's operation durations against those the model's
operation model recorded), which sees a change of the operator's habits within minutes where
the errors take many, and the **areas check** (runtime/learning/areacheck.py: where each
operation ended against where it ended before), which sees the areas move within a minute where
the errors took 5; any one makes the model *drifted* (``drift_by`` says which).

A model of the ``place_s`` target predicts the place action's duration instead: its check is
completed by :meth:`ModelFitMonitor.place_done` when the action ends (the realized duration),
and the baseline is its test MSE in s^2. Place durations have a long tail: an operator who
stays in the stop zone holds one place for a minute, and that one check alone put the windowed
MSE of a well-fitting model at 36x its baseline (paper-real-calm's model on 60 min of data,
greedy, 100 tasks of the unchanged cell). So each check's squared error enters the window
winsorized at ``clip_sigma`` (4) standard deviations of the baseline, ``(4 sigma)^2 = 16 x
baseline``: one check can add at most 16/window of the baseline (0.5x for 30), a change of the
cell moves many checks.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from runtime.learning.areacheck import AreasCheck
from runtime.learning.features import model_inputs
from runtime.learning.opcheck import OperationsCheck, step_up_at


@dataclass(frozen=True)
class FitCheck:
    """One prediction compared with what followed."""

    t_s: float  # when the decision was taken
    box: int
    predicted: float  # the model's mean s over the horizon (place_s: the place's duration)
    realized: float  # the mean s the cell ran at over the same N+1 samples (or the duration)

    @property
    def error_sq(self) -> float:
        return (self.predicted - self.realized) ** 2


@dataclass
class _Pending:
    t_s: float
    box: int
    predicted: float
    s: list[float] = field(default_factory=list)


def baseline_mse(meta: dict) -> float:
    """The error a model is expected to make: its test MSE, or, for a model a retraining validated
    on held-out recent data (runtime/learning/retrain.py), the larger of that and its MSE
    on those data (blocked in time, as the checks here are; a model trained on a few
    minutes of data has an optimistic test MSE by sample)."""
    test = float(meta["test_mse"])
    val = (meta.get("lineage") or {}).get("validation") or {}
    held = val.get("candidate_mse")
    return max(test, float(held)) if isinstance(held, int | float) else test


class ModelFitMonitor:
    """Online check of a :class:`runtime.learning.model.SlowdownModel` (see the module)."""

    def __init__(self, model, *, window: int = 60, ratio: float = 5.0,
                 min_checks: int | None = None, clip_sigma: float = 4.0,
                 operations: bool = True, operations_window: int = 20,
                 operations_limit: float = 2.5, areas: bool = True) -> None:
        min_checks = window if min_checks is None else min_checks
        if window < 1 or min_checks < 1 or min_checks > window or ratio <= 1.0:
            raise ValueError("need window >= min_checks >= 1 and ratio > 1")
        self.model = model
        meta = model.meta
        n_ahead = meta.get("n_ahead") or round(meta["horizon_s"] / meta.get("dt_s", 0.1))
        self.n_samples = int(n_ahead) + 1
        self.baseline_mse = baseline_mse(model.meta)
        self.clip_sq = clip_sigma ** 2 * self.baseline_mse  # one check's most in the window
        self.target = getattr(model, "target", "mean_s")
        self.window, self.ratio, self.min_checks = window, ratio, min_checks
        self.recent: deque[FitCheck] = deque(maxlen=window)
        self.checks = 0
        self.errors_drifted = False  # the slowdown predictions' check
        self._pending: list[_Pending] = []
        # and the operator's operations (runtime/learning/opcheck.py), from the durations the
        # model's operation model recorded
        ops = getattr(model, "operations", None)
        self.operations = (OperationsCheck(ops.durations_s, window=operations_window,
                                           limit=operations_limit)
                           if operations and ops is not None else None)
        # and where the operations end (runtime/learning/areacheck.py)
        gt = getattr(model, "goal_table", None)
        self.areas = AreasCheck(len(gt.mu)) if areas and gt is not None else None

    @property
    def drifted(self) -> bool:
        """The model no longer fits: its predictions' error, or the operations' durations."""
        return (self.errors_drifted or (self.operations is not None and self.operations.changed)
                or (self.areas is not None and self.areas.changed))

    @property
    def drift_by(self) -> str | None:
        if self.errors_drifted:
            return "errors"
        if self.operations is not None and self.operations.changed:
            return "operations"
        if self.areas is not None and self.areas.changed:
            return "areas"
        return None

    def operation(self, t_s: float, op: int, x_h: np.ndarray | None = None) -> float | None:
        """The operator's button: operation ``op`` started at ``t_s`` (the operator estimated
        at ``x_h``: the areas check); returns the surprise of the operation that ended, when it
        was checked."""
        if self.areas is not None:
            self.areas.press(t_s, op, x_h)
        if self.operations is not None:
            return self.operations.press(t_s, op)
        return None

    def decision(self, t_s: float, box: int, x_r: np.ndarray, x_h: np.ndarray | None,
                 g_r: np.ndarray, h_op: int | None, v_h: np.ndarray | None = None,
                 t_op_s: float | None = None) -> float | None:
        """A box was chosen; returns the model's prediction, or None when there is no fresh
        human estimate or no known operation (then there is nothing to check)."""
        mu = self.model.goal_table.mu
        if x_h is None or h_op is None or not (0 <= h_op < len(mu)):
            return None
        x, _ = model_inputs(self.model, np.asarray(x_r, dtype=np.float32),
                            np.asarray(x_h, dtype=np.float32),
                            np.asarray(g_r, dtype=np.float32)[None, :], mu[h_op], v_h, t_op_s)
        pred = float(self.model.predict(x)[0])
        self._pending.append(_Pending(t_s, box, pred))
        return pred

    def place_done(self, t_s: float) -> list[FitCheck]:
        """The place action of the oldest pending decision ended at ``t_s`` (target place_s;
        nothing for a mean_s model, whose checks complete by samples)."""
        if self.target != "place_s" or not self._pending:
            return []
        p = self._pending.pop(0)
        c = FitCheck(p.t_s, p.box, p.predicted, float(t_s - p.t_s))
        self.add_check(c)
        return [c]

    def add_check(self, c: FitCheck) -> None:
        """One completed check into the window (the controller's by place_done and sample;
        a recorded shift's by runtime/learning/fitreplay.py)."""
        self.recent.append(c)
        self.checks += 1
        self._update()

    def sample(self, s: float) -> list[FitCheck]:
        """One recorded 10 Hz sample of s; returns the checks whose horizon it completes."""
        if self.target == "place_s":
            return []
        done = []
        for p in self._pending:
            p.s.append(float(s))
        while self._pending and len(self._pending[0].s) >= self.n_samples:
            p = self._pending.pop(0)
            c = FitCheck(p.t_s, p.box, p.predicted, float(np.mean(p.s[:self.n_samples])))
            self.add_check(c)
            done.append(c)
        return done

    def new_run(self) -> None:
        """A run boundary: windows in progress cannot complete."""
        self._pending.clear()
        if self.operations is not None:
            self.operations.new_run()
        if self.areas is not None:
            self.areas.new_run()

    def onset_t_s(self) -> float | None:
        """Where in the window the errors went up: the decision time of the first check after
        the split of the window's (winsorized) squared errors into a before and an after that
        best separates their means (the least-squares change point of a step up; at least
        ``min_side`` checks either side); None without a full enough window. A retraining for
        a drift alarm learns from the data since then: a window of 60 checks reaches about 15
        minutes back, most of it from before the change (measured on the busy paper-real,
        bench/adaptation.py: changes at minute 60.0, estimates 59.9-60.4). When the operations
        check alarmed first, its own onset (runtime/learning/opcheck.py)."""
        if self.drift_by == "operations":
            return self.operations.onset_t_s()
        if self.drift_by == "areas":
            return self.areas.onset_t_s()
        min_side = 5
        n = len(self.recent)
        if n < 2 * min_side:
            return None
        i = step_up_at(np.minimum([c.error_sq for c in self.recent], self.clip_sq), min_side)
        return self.recent[0 if i is None else i].t_s

    @property
    def recent_mse(self) -> float | None:
        if not self.recent:
            return None
        return float(np.mean([min(c.error_sq, self.clip_sq) for c in self.recent]))

    def _update(self) -> None:
        m = self.recent_mse
        if len(self.recent) < self.min_checks or m is None:
            return
        if not self.errors_drifted and m > self.ratio * self.baseline_mse:
            self.errors_drifted = True
        elif self.errors_drifted and m < self.ratio / 1.5 * self.baseline_mse:
            self.errors_drifted = False

    def status(self) -> dict:
        m = self.recent_mse
        return {"checks": self.checks, "window": len(self.recent),
                "recent_mse": None if m is None else round(m, 6),
                "baseline_mse": round(self.baseline_mse, 6),
                "ratio": None if m is None else round(m / self.baseline_mse, 2),
                "drifted": self.drifted, "drift_by": self.drift_by,
                "operations": None if self.operations is None else self.operations.status(),
                # the areas check's, once it has checked an operation's place
                **({"areas": self.areas.status()} if self.areas is not None
                   and self.areas.checked else {})}
