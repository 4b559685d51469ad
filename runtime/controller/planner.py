"""Runs a scheduling decision without blocking the controller's tick.

In virtual time (the simulator) a decision is computed at once, when it is asked for: the
world does not move while the policy thinks, which makes runs reproducible. In real time
(hardware, emulator) the policy runs in a worker thread, so that Monte Carlo can plan during
the pick as the paper does, and the tick loop keeps reading the robot and the buttons; the
controller polls :meth:`DecisionRunner.poll` each tick. A decision that is no longer wanted
(pause, stop, fault) is cancelled: its result is dropped when it arrives.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from runtime.scheduling.base import Decision, DecisionContext, Policy


@dataclass
class _Job:
    generation: int
    policy_name: str
    started_s: float
    result: Decision | None = None
    error: BaseException | None = None
    done: bool = False
    wall_s: float = 0.0
    thread: threading.Thread | None = None


class DecisionRunner:
    """``threaded``: run policies in a worker thread. ``quick_wait_s``: after starting one,
    wait at most this long for it (a greedy decision takes well under a millisecond, so it is
    taken in the same tick instead of 100 ms later; Monte Carlo runs on in the background)."""

    def __init__(self, threaded: bool, quick_wait_s: float = 0.005) -> None:
        self.threaded = threaded
        self.quick_wait_s = quick_wait_s
        self._generation = 0
        self._job: _Job | None = None
        self._lock = threading.Lock()
        self.last_context_t_s: float | None = None  # when the state of the last decision was seen
        self.last_wall_s: float | None = None  # how long the policy took (wall clock)

    @property
    def pending(self) -> bool:
        """A decision was asked for and not yet taken with :meth:`poll`."""
        return self._job is not None

    def start(self, policy: Policy, ctx: DecisionContext) -> None:
        """Ask ``policy`` for a decision on ``ctx`` (replaces any pending one)."""
        self._generation += 1
        job = _Job(self._generation, getattr(policy, "name", type(policy).__name__), ctx.t_s)
        self._job = job
        if not self.threaded:
            self._run(job, policy, ctx)
            return
        t = job.thread = threading.Thread(target=self._run, args=(job, policy, ctx), daemon=True,
                                          name=f"decision-{job.generation}")
        t.start()
        if self.quick_wait_s > 0:
            t.join(self.quick_wait_s)

    def _run(self, job: _Job, policy: Policy, ctx: DecisionContext) -> None:
        t0 = time.perf_counter()
        try:
            result, error = policy.select(ctx), None
        except BaseException as e:  # handed to the controller, which faults
            result, error = None, e
        with self._lock:
            job.result, job.error, job.done = result, error, True
            job.wall_s = time.perf_counter() - t0

    def poll(self) -> Decision | None:
        """The decision once it is ready (then no longer pending); raises the policy's error."""
        job = self._job
        if job is None:
            return None
        with self._lock:
            if not job.done:
                return None
        self._job = None
        self.last_context_t_s, self.last_wall_s = job.started_s, job.wall_s
        if job.error is not None:
            raise job.error
        return job.result

    def wait(self) -> Decision | None:
        """:meth:`poll`, after waiting for the pending decision to finish (a replay takes a
        decision at the tick the recording took it, however long the policy takes here)."""
        job = self._job
        if job is not None and job.thread is not None:
            job.thread.join()
        return self.poll()

    def cancel(self) -> None:
        self._job = None
