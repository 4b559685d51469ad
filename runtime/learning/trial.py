"""The trial after a swap: is the new model better on the cell than the one it replaced?

A retrained candidate is swapped in when it validated better than the running model on a few
minutes of held-out recent data (runtime/learning/validation.py). That is little data: a
candidate can pass on them and still fit the cell worse than its parent. So for the first
``places`` place motions after such a swap, the model swapped out goes on predicting beside
the new one, in the shadow: a second :class:`~runtime.learning.monitor.ModelFitMonitor` on
the parent gets the same decisions and the same samples as the controller's own check, and
each place motion gives a *pair* of squared errors, the new model's and the parent's, on the
same decision (each model with its own goal table, as each would decide). Both winsorized at
the larger of the two monitors' clips (one long place adds at most that much to either).

After ``places`` pairs the trial decides: the new model **failed** when its mean squared error
is above ``(1 + margin)`` times the parent's and the difference is at least ``min_z``
standard errors of the paired differences (a new model that is only as good as its parent,
or better, stays; so does one that is worse by less than the noise of ``places`` pairs).
A new model far worse than its parent need not run all ``places``: from ``early_places``
(10) pairs on, the trial fails it as soon as the same rule holds at ``early_min_z`` (3.0)
standard errors (it can fail early, never pass early). Checked at each pair from
``early_places`` on, the stricter ``early_min_z`` keeps the false failures of a model as good
as its parent low: with the two models' squared errors drawn from one distribution
(exponential, log-normal), 0.9-1.4 % of trials fail early and 1.8-2.2 % at the end (4,000
trials each). On bench/adaptation.py (README) it fired once in 12 shifts with a change: a
candidate 2.8x worse than its parent, rolled back after 15 place motions instead of 30.
A failed trial is a ``model_trial`` event with ``verdict`` "failed"; the learner
(runtime/learning/learner.py) then rolls the registry back to the parent, which the cell
swaps in at its next task boundary. Nothing of this runs the policy: the parent only predicts
at the decisions the new model took.

The shadow costs one more forward pass of the network per place decision (the model check's
own: ~0.1 ms on the cell PC) and nothing per sample but appending s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.learning.monitor import FitCheck, ModelFitMonitor


@dataclass(frozen=True)
class TrialResult:
    verdict: str  # "passed" or "failed"
    places: int
    new_mse: float
    parent_mse: float
    z: float  # the mean paired difference (new - parent) in standard errors

    @property
    def ratio(self) -> float:
        return self.new_mse / self.parent_mse if self.parent_mse > 0 else float("inf")

    def as_dict(self) -> dict:
        return {"verdict": self.verdict, "places": self.places,
                "new_mse": round(self.new_mse, 6), "parent_mse": round(self.parent_mse, 6),
                "ratio": round(self.ratio, 3), "z": round(self.z, 2)}

    def describe(self) -> str:
        return (f"on the {self.places} place motions after the swap its squared error was "
                f"{self.ratio:.2f}x its parent's ({self.new_mse:.4g} vs {self.parent_mse:.4g}"
                f", {self.z:+.1f} standard errors)")


def decide(new_sq: np.ndarray, parent_sq: np.ndarray, *, margin: float,
           min_z: float) -> TrialResult:
    """The verdict on paired squared errors (see the module)."""
    new_sq = np.asarray(new_sq, dtype=float)
    parent_sq = np.asarray(parent_sq, dtype=float)
    n = len(new_sq)
    d = new_sq - parent_sq
    se = float(np.std(d, ddof=1) / np.sqrt(n)) if n > 1 else float("inf")
    mean_d = float(np.mean(d)) if n else 0.0
    z = mean_d / se if se > 0 else (float("inf") if mean_d > 0 else 0.0)
    m_new, m_par = float(np.mean(new_sq)) if n else 0.0, float(np.mean(parent_sq)) if n else 0.0
    worse = n > 1 and m_new > (1.0 + margin) * m_par and z >= min_z
    return TrialResult("failed" if worse else "passed", n, m_new, m_par, z)


def judge(pairs: list[tuple[float, float]], *, places: int, margin: float, min_z: float,
          early_places: int = 0, early_min_z: float = 3.0) -> TrialResult | None:
    """The verdict on the (new, parent) squared errors so far, or None while there is none:
    after ``places`` pairs :func:`decide` at ``min_z``; before, from ``early_places`` pairs on
    (0: never), a failure at ``early_min_z`` only (see the module)."""
    n = len(pairs)
    if n < places:
        if not early_places or n < early_places:
            return None
        a = np.array(pairs, dtype=float)
        early = decide(a[:, 0], a[:, 1], margin=margin, min_z=early_min_z)
        return early if early.verdict == "failed" else None  # never passed early
    a = np.array(pairs[:places], dtype=float)
    return decide(a[:, 0], a[:, 1], margin=margin, min_z=min_z)


class SwapTrial:
    """The trial of ``new`` (the controller's monitor of the model swapped in) against the
    ``parent`` model, over ``places`` place motions (see the module). Fed on the tick by the
    controller: :meth:`decision` beside the new monitor's, :meth:`sample` /
    :meth:`place_done` with the checks the new monitor just completed."""

    def __init__(self, new: ModelFitMonitor, parent, *, label: str, places: int = 30,
                 margin: float = 0.1, min_z: float = 2.0, early_places: int = 0,
                 early_min_z: float = 3.0) -> None:
        if places < 2:
            raise ValueError("a trial needs at least 2 place motions")
        if early_places and not 2 <= early_places <= places:
            raise ValueError(f"early_places {early_places}: expected 0 (off) or 2..{places}")
        self.label = label
        self.places, self.margin, self.min_z = places, margin, min_z
        self.early_places, self.early_min_z = early_places, early_min_z
        self.new = new
        self.shadow = ModelFitMonitor(parent, window=places, ratio=1e9, operations=False)
        self.clip_sq = max(new.clip_sq, self.shadow.clip_sq)
        self._shadow_done: dict[tuple[float, int], FitCheck] = {}
        self.pairs: list[tuple[float, float]] = []
        self.result: TrialResult | None = None

    @property
    def done(self) -> bool:
        return self.result is not None

    def decision(self, t_s: float, box: int, x_r, x_h, g_r, h_op, v_h=None,
                 t_op_s=None) -> None:
        if not self.done:
            self.shadow.decision(t_s, box, x_r, x_h, g_r, h_op, v_h=v_h, t_op_s=t_op_s)

    def sample(self, s: float, new_checks: list[FitCheck]) -> TrialResult | None:
        if self.done:
            return None
        return self._pair(self.shadow.sample(s), new_checks)

    def place_done(self, t_s: float, new_checks: list[FitCheck]) -> TrialResult | None:
        if self.done:
            return None
        return self._pair(self.shadow.place_done(t_s), new_checks)

    def new_run(self) -> None:
        """A run boundary: the pending checks of both are dropped (the controller's monitor
        drops its own)."""
        self.shadow.new_run()
        self._shadow_done.clear()

    def _pair(self, shadow_checks: list[FitCheck], new_checks: list[FitCheck]
              ) -> TrialResult | None:
        for c in shadow_checks:
            self._shadow_done[(round(c.t_s, 6), c.box)] = c
        for c in new_checks:
            p = self._shadow_done.pop((round(c.t_s, 6), c.box), None)
            if p is None:  # the parent had nothing to predict there (no estimate, no operation)
                continue
            self.pairs.append((min(c.error_sq, self.clip_sq), min(p.error_sq, self.clip_sq)))
        self.result = judge(self.pairs, places=self.places, margin=self.margin,
                            min_z=self.min_z, early_places=self.early_places,
                            early_min_z=self.early_min_z)
        return self.result

    def status(self) -> dict:
        return {"model": self.label, "places": min(len(self.pairs), self.places),
                "of": self.places, "early_places": self.early_places,
                "result": None if self.result is None else self.result.as_dict()}
