"""What the recorded button presses say about the operator: an operation model for planning.

The paper's Monte Carlo planner (Alg. 3, line 4) draws the human goal of every rollout step
uniformly from the goal set: the future of the operator does not depend on what the operator is
doing now. In a cell where an operation lasts longer than a robot action, that throws away the
one thing the cell knows: the operator who has just started an operation will most likely still
be at it when the next box is placed.

``OperationModel`` is learned from the same recording as the slowdown model, from the h_op
column (the last operation button pressed) and g_r (which tells when a place action starts):

- ``transitions[i][j]``: how often operation j followed operation i (rows normalized; a row
  never observed falls back to uniform over the other operations);
- ``durations_s[j]``: the observed durations of operation j (button to next button; the first
  and last operation of every recording segment are cut off and not counted);
- ``task_s``: the mean time between the starts of two place actions (one robot task).

``sample_ops`` draws the operation of the operator at given future times, as a semi-Markov
process: the current operation lasts a duration drawn from its observed durations that are
longer than the time already spent in it, then the next one follows the transition row, and so
on. The planner asks for the operation in the middle of each future robot task. Nothing here
sees the safety function or the simulator: it is execution data only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from runtime.dataset import Dataset
from runtime.learning.features import segments

MAX_DURATIONS = 512  # durations kept per operation (evenly spaced order statistics beyond)


@dataclass
class OperationModel:
    names: tuple[str, ...]
    transitions: np.ndarray  # (J, J) rows sum to 1
    durations_s: list[np.ndarray]  # per operation, sorted
    task_s: float
    _cache: tuple | None = field(default=None, init=False, repr=False, compare=False)

    # ------------------------------------------------------------------ learning
    @classmethod
    def from_dataset(cls, ds: Dataset) -> OperationModel:
        names = tuple(ds.meta["ops"])
        J = len(names)
        counts = np.zeros((J, J))
        durs: list[list[float]] = [[] for _ in range(J)]
        task_gaps: list[float] = []
        for a, b in segments(ds):
            ops, t = ds.h_op[a:b], ds.t_s[a:b]
            change = np.flatnonzero(np.diff(ops) != 0) + 1
            starts = [i for i in change if ops[i] >= 0]
            for i in starts:
                if ops[i - 1] >= 0:
                    counts[ops[i - 1], ops[i]] += 1
            # an operation's duration is known from its button to the next one
            for i0, i1 in zip(starts[:-1], starts[1:], strict=False):
                durs[ops[i0]].append(float(t[i1] - t[i0]))
            # robot tasks: g_r alternates box, pick point, box, ...: a task spans two changes
            moved = np.flatnonzero(np.any(np.diff(ds.g_r[a:b], axis=0) != 0, axis=1)) + 1
            if len(moved) > 2:
                task_gaps.extend((t[moved[2:]] - t[moved[:-2]]).tolist())
        trans = np.zeros((J, J))
        for i in range(J):
            if counts[i].sum() > 0:
                trans[i] = counts[i] / counts[i].sum()
            else:
                trans[i] = (1.0 - np.eye(J)[i]) / max(J - 1, 1) if J > 1 else 1.0
        durations = [_thin(np.sort(np.asarray(d, dtype=float))) for d in durs]
        task_s = float(np.median(task_gaps)) if task_gaps else float("nan")
        return cls(names, trans, durations, task_s)

    # ------------------------------------------------------------------ storage
    def to_json(self) -> dict:
        return {"names": list(self.names),
                "transitions": np.round(self.transitions, 6).tolist(),
                "durations_s": [np.round(d, 3).tolist() for d in self.durations_s],
                "task_s": round(self.task_s, 3)}

    @classmethod
    def from_json(cls, d: dict) -> OperationModel:
        names = tuple(d["names"])
        J = len(names)
        trans = np.asarray(d["transitions"], dtype=float)
        if trans.shape != (J, J):
            raise ValueError(f"transitions: expected {J}x{J} values, got shape {trans.shape}")
        durs = d["durations_s"]
        if len(durs) != J:
            raise ValueError(f"durations_s: expected {J} lists, got {len(durs)}")
        return cls(names, trans, [np.sort(np.asarray(x, dtype=float)) for x in durs],
                   float(d["task_s"]))

    @property
    def usable(self) -> bool:
        """Enough was observed to plan with it (every operation has a duration, a task time)."""
        return bool(np.isfinite(self.task_s) and self.task_s > 0
                    and all(len(d) for d in self.durations_s))

    # ------------------------------------------------------------------ sampling
    def sample_ops(self, rng: np.random.Generator, op: int, elapsed_s: float | None,
                   times_s: np.ndarray, n: int) -> np.ndarray:
        """(n, len(times_s)) operation indices at the future times ``times_s`` (seconds from
        now, increasing) for an operator in operation ``op`` for ``elapsed_s`` already (None:
        unknown, drawn as a uniform fraction of a duration)."""
        times_s = np.asarray(times_s, dtype=float)
        J = len(self.names)
        out = np.empty((n, len(times_s)), dtype=np.int64)
        d0 = self.durations_s[op]
        if elapsed_s is None:
            total = d0[rng.integers(0, len(d0), n)]
            remaining = total * rng.random(n)
        else:
            longer = d0[d0 > elapsed_s]
            if len(longer) == 0:  # already longer than ever seen: about to end
                remaining = np.zeros(n)
            else:
                remaining = longer[rng.integers(0, len(longer), n)] - elapsed_s
        cur = np.full(n, op, dtype=np.int64)
        end = remaining
        cum, lens, table = self._tables()
        for k, tk in enumerate(times_s):
            # advance every rollout whose current operation ended before tk (at most 64
            # operations per interval: a bound, durations are >= 1 ms)
            for _ in range(64):
                due = end <= tk
                if not due.any():
                    break
                u = rng.random(int(due.sum()))
                nxt = (u[:, None] > cum[cur[due]]).sum(axis=1)
                nxt = np.minimum(nxt, J - 1)
                cur[due] = nxt
                pick = (rng.random(len(nxt)) * lens[nxt]).astype(np.int64)
                dur = table[nxt, pick]
                end[due] = end[due] + np.maximum(dur, 1e-3)
            out[:, k] = cur
        return out


    def _tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cumulative transition rows, durations per operation, durations padded to a
        matrix), built once: the sampler runs for every chunk of rollouts."""
        if self._cache is None:
            lens = np.array([len(d) for d in self.durations_s])
            table = np.zeros((len(self.names), max(1, int(lens.max()))))
            for j, d in enumerate(self.durations_s):
                table[j, :len(d)] = d
            self._cache = (np.cumsum(self.transitions, axis=1), lens, table)
        return self._cache


def _thin(d: np.ndarray) -> np.ndarray:
    if len(d) <= MAX_DURATIONS:
        return d
    q = np.linspace(0, len(d) - 1, MAX_DURATIONS).round().astype(int)
    return d[q]
