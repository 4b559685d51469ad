"""Are the operator's operations still where they were? The areas check.

The slowdown model's check (runtime/learning/monitor.py) sees the operator's work areas move
only through the slowdowns the moved operator causes, once its 60-check window holds enough of
them: bench/adaptation.py's areas change (every area mirrored across the robot's x-z plane)
was alarmed 4.6-4.9 minutes after it, and with a model 20-25 % off the informed oracle
meanwhile, those minutes alone cost the hour after the change ~1.5-2 points (issue 31: the
adapting cell within 2 points of a full retraining). Where each operation happens is seen at
once: the operator presses the next operation's button where the last one ended (the
simulated operator does, sim_backends/human.py), so the estimated position at the press is the
ended operation's place.

Not against the goal table: its places are each operation's mean position in the training
data, the walk to the operation included (the button starts it), 0.24-0.69 m from where the
operations of the unchanged busy paper-real ended (measured, bench/adaptation.py, seed 1). So
the check learns each operation's place from its first ``learn`` (3) ends after the model
started (the cell the model runs on), and from then on each end gives the ended operation's
*offset*: the horizontal distance from that place. It keeps the last ``window`` (4) offsets
and calls the areas *moved* when ``need`` (3) of them are above ``tol_m`` (0.5 m), and not any
more when at most one is. On the unchanged cell an end's distance from the mean of three is
the operator's spread about the goal (paper-real: goal sigma 0.1 m, jitter 0.03 m: ~0.15 m on
average, above 0.5 m with probability ~1e-4 per operation); an area that moved more than
~0.6 m moves every one of its offsets. Onset (where a retraining's data of the changed cell
begin): the start of the first moved operation in the window. An operation whose start is not
known (the first after a run boundary), or a press without a fresh estimate of the operator, is
not checked; an operation whose place is not learnt yet is not checked either (a change within
the first ends after a swap is left to the errors' check). Measured: docs/results/adaptation.md
(2026-12-22).
"""

from __future__ import annotations

from collections import deque

import numpy as np

TOL_M = 0.5
WINDOW = 4
NEED = 3
LEARN = 3


class AreasCheck:
    """See the module. ``n_ops``: the cell's operations."""

    def __init__(self, n_ops: int, *, tol_m: float = TOL_M, window: int = WINDOW,
                 need: int = NEED, learn: int = LEARN) -> None:
        if not 1 <= need <= window:
            raise ValueError(f"areas check: need 1 <= need ({need}) <= window ({window})")
        if not tol_m > 0 or learn < 1:
            raise ValueError(f"areas check: need tol_m > 0 and learn >= 1, got {tol_m}, {learn}")
        self.n_ops = int(n_ops)
        self.tol_m, self.window, self.need, self.learn = float(tol_m), int(window), int(need), \
            int(learn)
        self.ends: list[list[np.ndarray]] = [[] for _ in range(self.n_ops)]  # the first ends
        self.recent: deque[tuple[float, float]] = deque(maxlen=window)  # (start t_s, offset)
        self.changed = False
        self._op: int | None = None
        self._since: float | None = None
        self.checked = 0

    def place(self, op: int) -> np.ndarray | None:
        """Operation ``op``'s place (x, y) as learnt, or None before ``learn`` ends."""
        e = self.ends[op]
        return np.mean(e, axis=0) if len(e) >= self.learn else None

    def press(self, t_s: float, op: int, x_h) -> float | None:
        """Operation ``op`` started at ``t_s`` with the operator estimated at ``x_h`` (None: no
        fresh estimate); returns the ended operation's offset in m, when it was checked."""
        ended, since = self._op, self._since
        if ended is not None and op == ended:  # the same operation still: it goes on
            return None
        self._op, self._since = int(op), float(t_s)
        if ended is None or since is None or x_h is None or not 0 <= ended < self.n_ops:
            return None
        xy = np.asarray(x_h, dtype=float)[:2]
        ref = self.place(ended)
        if ref is None:
            self.ends[ended].append(xy)
            return None
        d = float(np.linalg.norm(xy - ref))
        self.recent.append((since, d))
        self.checked += 1
        moved = sum(1 for _, v in self.recent if v > self.tol_m)
        if not self.changed and moved >= self.need:
            self.changed = True
        elif self.changed and moved <= 1:
            self.changed = False
        return d

    def new_run(self) -> None:
        """A run boundary: the operation under way's start is not known."""
        self._op = self._since = None

    def onset_t_s(self) -> float | None:
        """The start of the first moved operation in the window (None: none moved). An area
        that did not move (paper-real's refill, on the mirror plane) may come between."""
        return next((t for t, d in self.recent if d > self.tol_m), None)

    def status(self) -> dict:
        return {"window": len(self.recent), "tol_m": self.tol_m, "need": self.need,
                "moved": sum(1 for _, v in self.recent if v > self.tol_m),
                "offsets_m": [round(v, 3) for _, v in self.recent], "changed": self.changed}
