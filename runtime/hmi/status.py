"""The live status line in the terminal that runs `hrc-cell run`.

One line: time, state, s, the current operation, the chosen box and the predicted s for each
box, tasks done, with a model registry the running model, a retraining under way or the last
decision (``model=``, ``retrain=``, ``last=``, runtime/learning/learner.py), a swap trial under
way (``trial=12/30``, runtime/learning/trial.py), the model's recent
error over its test MSE (``fit=``, see runtime/learning/monitor.py), and any pause reason,
fault or warning; beside an overload warning, which process is short of CPU
(``CPU:``, runtime/controller/cpuwatch.py). On a terminal it is rewritten in place (at
most ``period_s`` apart); on a pipe or a log file a new line is written whenever the state,
the task or a warning changes, so a log stays readable.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def format_status(snap: dict, width: int = 160) -> str:
    """The status line for one controller snapshot."""
    parts = [f"t={snap['t_s']:9.1f}s", f"{snap['state']:<17}"]
    s = snap.get("s")
    parts.append("s=  -  " if s is None else f"s={s:4.2f}")
    if snap.get("h_op_name"):
        parts.append(f"op={snap['h_op_name']}")
    if snap.get("box"):
        parts.append(f"box={snap['box']}")
    elif snap.get("last_box"):
        parts.append(f"(last box={snap['last_box']})")
    preds = snap.get("predictions")
    if preds:
        parts.append("pred[" + " ".join(
            f"{k}:{'-' if v is None else f'{v:.2f}'}" for k, v in preds.items()) + "]")
    done = f"tasks={snap['tasks_done']}"
    if snap.get("max_tasks"):
        done += f"/{snap['max_tasks']}"
    parts.append(done)
    parts.append(f"policy={snap['policy']}")
    lrn = snap.get("learning")  # the model registry's running model, a retraining under way
    if lrn:
        parts.append(f"model={lrn['running']}" + (f"->{lrn['staged']}" if lrn.get("staged")
                                                  else ""))
        job = lrn.get("job")
        if job:
            parts.append(f"retrain={job['id']}:{job['stage']}:{job['fraction'] * 100:.0f}%")
        elif lrn.get("last"):
            parts.append(f"last={lrn['last']['model']}:{lrn['last']['verdict']}")
    trial = snap.get("model_trial")  # the new model's trial against its parent, under way
    if trial and trial.get("result") is None:
        parts.append(f"trial={trial['places']}/{trial['of']}")
    fit = snap.get("model_fit")
    if fit and fit.get("ratio") is not None:  # the model's recent error / its test MSE
        parts.append(f"fit={fit['ratio']:.1f}x")
    if snap.get("pause_reasons"):
        parts.append("PAUSED:" + ",".join(snap["pause_reasons"]))
    if snap.get("fault"):
        parts.append("FAULT: " + snap["fault"].splitlines()[0])
    warnings = snap.get("warnings") or {}
    for w in warnings.values():
        parts.append("WARN: " + w)
    cpu = (snap.get("timing") or {}).get("cpu")
    if cpu and any(k.startswith("overload") for k in warnings):  # why the PC cannot keep up
        parts.append("CPU: " + cpu["text"])
    line = " ".join(parts)
    return line if len(line) <= width else line[: width - 1] + "…"


class StatusLine:
    def __init__(self, stream: TextIO | None = None, period_s: float = 0.25) -> None:
        self.stream = stream if stream is not None else sys.stderr
        try:
            self.tty = self.stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.period_s = period_s
        self._last_wall = -1e9
        self._last_key: tuple | None = None
        self.lines = 0

    def update(self, snap: dict, force: bool = False) -> None:
        key = (snap["state"], snap["tasks_done"], tuple(snap.get("pause_reasons") or ()),
               snap.get("fault"), tuple(sorted((snap.get("warnings") or {}).items())))
        now = time.monotonic()
        if self.tty:
            if not force and now - self._last_wall < self.period_s and key == self._last_key:
                return
            self.stream.write("\r\x1b[2K" + format_status(snap))
        else:
            if not force and key == self._last_key:
                return
            self.stream.write(format_status(snap, width=1000) + "\n")
        self.stream.flush()
        self._last_wall = now
        self._last_key = key
        self.lines += 1

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
