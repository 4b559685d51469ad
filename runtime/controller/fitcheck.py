"""The model check on the tick of the cell controller (runtime/controller/core.py): does the
running model still fit the cell, and, after a retrained model was swapped in, does it fit
better than the one it replaced?

Every place decision gives the model check (runtime/learning/monitor.py) a prediction, each
recorded sample or place end completes checks; ``model_check`` events record them, a
``model_drift`` event and the HMI's model warning say when the model no longer fits
(``model_fits_again`` when it does again). After a swap staged with a trial (the learner's
promoted candidates, runtime/learning/learner.py) the model swapped out predicts in the shadow
(runtime/learning/trial.py) until the trial's place motions are in; its verdict is a
``model_trial`` event, which the learner acts on. A mixin of
:class:`~runtime.controller.core.CellController`.
"""

from __future__ import annotations

from typing import Any

from runtime.learning.monitor import ModelFitMonitor
from runtime.learning.trial import SwapTrial


class FitCheckPhase:
    """The model check and the swap trial (a controller mixin)."""

    trial: SwapTrial | None = None

    def _fit_monitor(self, model) -> ModelFitMonitor | None:
        st = self.settings
        if model is None or not st.model_check:
            return None
        return ModelFitMonitor(model, window=st.model_check_window, ratio=st.model_check_ratio,
                               operations=st.model_check_operations,
                               operations_window=st.model_check_operations_window,
                               operations_limit=st.model_check_operations_limit,
                               areas=st.model_check_areas)

    def _start_trial(self, parent_model: Any, label: str, spec: dict | None) -> None:
        """At a swap: a trial of the new model (``self.fit``'s) against ``parent_model``, the
        one swapped out, when the switch asked for one and both can be checked."""
        self.trial = None
        if not spec or self.fit is None or parent_model is None:
            return
        self.trial = SwapTrial(self.fit, parent_model, label=label,
                               places=int(spec["places"]), margin=float(spec["margin"]),
                               min_z=float(spec["min_z"]),
                               # absent from the switches of sessions recorded before the
                               # early verdict: off, so that they replay as they ran
                               early_places=int(spec.get("early_places", 0)),
                               early_min_z=float(spec.get("early_min_z", 3.0)))
        self._event("model_trial", verdict="started", model=label, places=self.trial.places)

    def _fit_decision(self, box: int, v_h, t_op_s) -> None:
        """A place motion starts for ``box``: the model check's prediction (and the shadow's)."""
        args = (self.now_s, box, self.rs.x_r_m, self.x_h, self.g_r, self.h_op)
        self.fit.decision(*args, v_h=v_h, t_op_s=t_op_s)
        if self.trial is not None:
            self.trial.decision(*args, v_h=v_h, t_op_s=t_op_s)

    def _fit_new_run(self) -> None:
        self.fit.new_run()
        if self.trial is not None:
            self.trial.new_run()

    def _check_fit(self, s: float | None = None, place_end_s: float | None = None) -> None:
        checks = (self.fit.sample(s) if place_end_s is None
                  else self.fit.place_done(place_end_s))
        for c in checks:
            st = self.fit.status()
            self._event("model_check", decision_t_s=round(c.t_s, 3), box=c.box,
                        predicted=round(c.predicted, 4), realized=round(c.realized, 4),
                        recent_mse=st["recent_mse"], ratio=st["ratio"])
        if self.trial is not None and not self.trial.done:
            res = (self.trial.sample(s, checks) if place_end_s is None
                   else self.trial.place_done(place_end_s, checks))
            if res is not None:
                self._event("model_trial", model=self.trial.label, why=res.describe(),
                            **res.as_dict())
        if self.fit.drifted and "model" not in self.warnings:
            st = self.fit.status()
            self._event("model_drift", **st)
            if st["drift_by"] == "operations":
                why = (f"the operator's last {st['operations']['window']} operations last "
                       f"otherwise than it learnt (surprise {st['operations']['mean_surprise']:.1f}"
                       f", limit {st['operations']['limit']:g})")
            elif st["drift_by"] == "areas":
                why = (f"{st['areas']['moved']} of the operator's last {st['areas']['window']} "
                       f"operations ended over {st['areas']['tol_m']:g} m from where it learnt "
                       "them")
            else:
                why = (f"its error over the last {st['window']} tasks is {st['ratio']:.1f}x its "
                       "test MSE")
            self._warn("model", f"the model no longer fits this cell: {why} (retrain on "
                                "recent data)")
        elif not self.fit.drifted and "model" in self.warnings:
            self._event("model_fits_again", **self.fit.status())
            self._warn("model", None)
