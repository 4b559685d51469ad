"""The adaptation experiment's clock for retrainings (issue 31): a retraining costs the virtual
cell its process's CPU time (or a fixed cost, or its wall time), so that the figures do not
move with the machine's load; the retraining process's CPU time as the learner sees it."""

from __future__ import annotations

import threading
import time

import pytest

from runtime.experiments.adaptation import RetrainClock
from runtime.learning.retrain import RetrainProcess

pytestmark = pytest.mark.timeout(300)  # a bound on hanging, not a speed check


class _Job:
    """A made-up retraining whose CPU time grows by one second per unit of work done."""

    def __init__(self) -> None:
        self.cpu = 0.0
        self.done = False
        self.wall_s = None
        self.started_wall = time.monotonic()

    def cpu_s(self) -> float:
        return self.cpu


class _Learner:
    """The learner's side the clock sees (busy, job, job_info, hold): a thread that does
    ``units`` units of work (``pause_s`` apart: a machine more or less loaded), then settles
    the job as ContinuousLearner._watch_job does, once ``hold`` lets it."""

    def __init__(self, now, units: int, pause_s: float) -> None:
        self.now, self.units, self.pause_s = now, units, pause_s
        self.job = self.job_info = None
        self.hold = None
        self.settled_at: float | None = None
        self._pending = False

    @property
    def busy(self) -> bool:
        return self._pending or self.job is not None

    def trigger(self) -> None:
        self._pending = True
        threading.Thread(target=self._work, daemon=True).start()

    def _work(self) -> None:
        time.sleep(self.pause_s)  # the learner's poll: the job starts a while later
        job = _Job()
        self.job, self.job_info = job, {"started_t_s": self.now()}
        self._pending = False
        for _ in range(self.units):
            time.sleep(self.pause_s)
            job.cpu += 1.0
        job.done = True
        while self.hold is not None and self.hold(job, self.job_info):
            time.sleep(0.001)
        self.settled_at = self.now()
        self.job = self.job_info = None


def _shift(units: int, pause_s: float, dt: float = 0.1, trigger_at: float = 10.0) -> tuple:
    """A virtual cell ticking ``dt`` until its job is settled; (started, settled) cell times."""
    state = {"t": 0.0}
    lr = _Learner(lambda: state["t"], units, pause_s)
    clock = RetrainClock("cpu", poll_s=0.0005).attach(lr, lambda: state["t"])
    started = None
    for _ in range(100_000):
        state["t"] = round(state["t"] + dt, 6)
        if state["t"] >= trigger_at and started is None:
            started = state["t"]
            lr.trigger()
        clock.pace()
        if lr.settled_at is not None:
            break
    return started, lr.settled_at, clock.held_ticks


def test_a_retraining_costs_the_cell_its_cpu_time_however_fast_the_machine():
    """30 units of work (30 CPU seconds) cost 30 cell seconds after the job started, whether
    the work is done fast or ten times slower in wall time (a loaded machine): the cell waits
    for the job, the job's result waits for the cell."""
    runs = [_shift(30, pause_s) for pause_s in (0.0005, 0.005)]
    for started, settled, held in runs:
        assert started is not None and settled is not None
        assert settled - started == pytest.approx(30.0, abs=0.1 + 1e-9)  # one tick
        assert held > 0  # the cell did wait for the job
    assert runs[0][1] == pytest.approx(runs[1][1], abs=0.1 + 1e-9)


def test_a_fixed_cost_and_bad_modes():
    state = {"t": 0.0}
    lr = _Learner(lambda: state["t"], 3, 0.0005)
    clock = RetrainClock(45.0).attach(lr, lambda: state["t"])
    job = _Job()
    job.cpu = 3.0  # whatever it took
    assert clock.hold(job, {"started_t_s": 0.0})
    state["t"] = 45.0
    assert not clock.hold(job, {"started_t_s": 0.0})
    assert RetrainClock("12").mode == 12.0
    assert RetrainClock("wall").cost_s(job) >= 0.0
    with pytest.raises(ValueError, match="expected cpu, wall or a number"):
        RetrainClock("fast")
    with pytest.raises(ValueError, match="at least 0"):
        RetrainClock(-1.0)


def test_the_retraining_process_reports_its_cpu_time_to_its_end(tmp_path):
    """A job directory without a job: the process refuses (exit 2) after importing; its CPU
    time is known once it has ended, and Popen's view of it agrees."""
    job = RetrainProcess(tmp_path)
    assert job.wait(timeout_s=120) == 2
    cpu = job.cpu_s()
    assert cpu > 0.0  # the interpreter's start and the imports
    assert job.poll() == 2 and job.proc.returncode == 2 and job.proc.poll() == 2
    assert job.cpu_s() == cpu  # final
    job.kill()  # ended already: nothing to do, no error
    assert job.returncode == 2
