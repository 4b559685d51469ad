"""Tick phase 5 of the cell controller (runtime/controller/core.py): the 10 Hz sample of a
recording state (the dataset row, the velocity history, the model check's sample) and the
status snapshot the terminal line, the web page and the live views read (any thread). A
mixin of :class:`~runtime.controller.core.CellController`.
"""

from __future__ import annotations

import numpy as np

from runtime.controller.machine import RECORDING_STATES


class ReportPhase:
    """The 10 Hz sample and the status the HMI reads (a controller mixin)."""

    # ------------------------------------------------------------------ recording
    def _record(self, now: float) -> None:
        if self.state not in RECORDING_STATES or self.rs is None:
            return
        s = float(self.rs.speed_scaling)
        self._task_s_sum += s
        self._task_s_n += 1
        if self._rec_tick % self.sample_every == 0:
            if self.recorder is not None:
                self.recorder.sample(now, self.rs.x_r_m, self.x_h, self.g_r,
                                     -1 if self.h_op is None else self.h_op, s)
            self.human_track.push(now, self.x_h)
            self.samples += 1
            self.history.append((now, s))
            if self.fit is not None:
                self._check_fit(s)
        self._rec_tick += 1

    # ------------------------------------------------------------------ status for the HMI
    def snapshot(self, history: bool = True) -> dict:
        """The status the terminal line and the web page show (any thread, JSON-ready)."""
        with self._lock:
            rs = self.rs
            d = self.last_decision
            preds = None
            if d is not None and d.scores is not None:
                preds = {n: (None if not np.isfinite(v) else round(float(v), 4))
                         for n, v in zip(self.box_names, d.scores, strict=False)}
            g_h = None
            if self.h_op is not None and self.h_op < len(self.goal_table.mu):
                g_h = [round(float(v), 4) for v in self.goal_table.mu[self.h_op]]
            cur_box = None
            if self.decision is not None:
                cur_box = self.box_names[self.decision.action]
            out = {
                "t_s": round(self.now_s, 3),
                "cell": self.cfg.name,
                "state": self.state,
                "mode": self.mode,
                "policy": self._wrapped.name,
                "backend": getattr(self.backend, "name", "?"),
                "pause_reasons": sorted(self.pause_reasons),
                "fault": self.fault_reason,
                "warnings": dict(self.warnings),
                "s": None if rs is None else round(float(rs.speed_scaling), 4),
                "slider": None if rs is None else round(float(rs.speed_slider), 4),
                "x_r_m": None if rs is None else [round(float(v), 4) for v in rs.x_r_m],
                "x_h_m": None if self.x_h is None else [round(float(v), 4) for v in self.x_h],
                "h_op": self.h_op,
                "h_op_name": None if self.h_op is None else self.op_names[self.h_op],
                "g_h_m": g_h,
                "task": self.task,
                "tasks_done": self.tasks_done,
                "max_tasks": self.max_tasks,
                "box": cur_box,
                "last_box": None if d is None else self.box_names[d.action],
                "predictions": preds,
                # greedy: the predicted mean s per box; Monte Carlo: its value per first box
                "prediction_kind": ("value" if self._wrapped.decide_at == "start_of_pick"
                                    else "mean_s"),
                "boxes": [{"name": n, "fill": int(f), "capacity": int(c)} for n, f, c in
                          zip(self.box_names, self.boxes.fill, self.boxes.capacity,
                              strict=True)],
                "samples": self.samples,
                "model_fit": None if self.fit is None else self.fit.status(),
                "model_trial": None if self.trial is None else self.trial.status(),
                "learning": None if self.learning is None else self.learning.status(),
                "exploration": None if self.explore is None else self.explore.status(),
                # the field trial (runtime/fieldtrial/live.py), when the run has one
                "field_trial": (None if getattr(self, "field_trial", None) is None
                                else self.field_trial.status()),
                "staged_policy": None if self._staged is None else self._staged.label,
                "operations": [{"name": a.name, "button": a.button}
                               for a in self.cfg.human.areas],
                "transitions": list(self.transitions)[-10:],
                "mean_exec_time_s": (round(self.exec_time_sum_s / self.tasks_done, 3)
                                     if self.tasks_done else None),
                "timing": self.timing.status(self),
            }
            if history:
                out["history"] = {"t_s": [round(t, 2) for t, _ in self.history],
                                  "s": [round(v, 4) for _, v in self.history]}
            return out
