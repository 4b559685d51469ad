"""Which process of the cell is short of CPU: what the operator sees beside an overload warning.

The overload warnings (:mod:`runtime.controller.timing`) say that the PC cannot keep up (the
human estimate too old when used, ticks late); they do not say why. On the cell PC the work is
spread over several processes: the controller, the perception worker (MediaPipe), the RTDE
receiver and control interfaces (:mod:`drivers.ur.remote`, one process each) and, while one
runs, a retraining. :class:`CpuWatch` samples them from ``/proc`` every ``interval_s`` (2 s) on
a thread of its own (never the tick's, never under the controller's lock) and keeps, per
process over the last interval:

- ``cpu_pct``: CPU time used (``/proc/PID/stat``, all its threads, ended ones included), in
  percent of one core (a process with several threads can use more than 100 %);
- ``wait_pct``: time its threads spent runnable but waiting for a core (the scheduler's run
  delay, ``/proc/PID/task/TID/schedstat``), in percent of the interval, summed over its live
  threads. This is what "short of CPU" means: a process that waits for a core is slowed by
  the others, whatever its own use; one that uses little and waits little is waiting for
  something else (the camera, the network);

and for the machine ``busy_pct`` (all cores, ``/proc/stat``, 100 % = every core busy) and the
number of cores. ``short`` names the process that waited most, when the PC was at least
``SHORT_BUSY_PCT`` (85 %) busy and that process waited at least ``SHORT_WAIT_PCT`` (25 %) of
the interval, and ``text`` says it in one line; ``wait_ms_per_run`` is its threads' mean wait
each time they were run (a wake-up's latency).

The figures are wall-clock measurements of this PC: they go to the status (web page, status
line beside an overload warning) and to the run's summary, never into a recorded event or a
decision, so a replayed session runs the same with or without them. Only a real-time session
(not the simulator, not a replay) starts the watch. Without ``schedstat`` (a kernel built
without it) ``wait_pct`` is None and only the CPU use is shown.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

INTERVAL_S = 2.0
_CLK_TCK = os.sysconf("SC_CLK_TCK")
# a process is short of CPU when the PC is this busy and its threads waited for a core this
# share of the interval: below, the waits are each wake-up's latency (the RTDE interfaces'
# threads, run 6,000-7,500 times a second, wait 30-50 % of the time at 50 % busy on 2 cores,
# 0.05 ms each time), not a want of cores
SHORT_BUSY_PCT = 85.0
SHORT_WAIT_PCT = 25.0


def read_process(pid: int, proc: Path = Path("/proc")
                 ) -> tuple[float, dict[int, tuple[float, int]] | None] | None:
    """(CPU seconds of the process since it started, its threads' ended ones included; per
    live thread (seconds it waited for a core, times it was run), or None without
    schedstat). None when the process is gone."""
    base = proc / str(pid)
    try:  # utime + stime: fields 14 and 15, counted after the command's closing parenthesis
        fields = (base / "stat").read_text().rsplit(")", 1)[1].split()
        cpu_s = (int(fields[11]) + int(fields[12])) / _CLK_TCK
        tids = os.listdir(base / "task")
    except (OSError, ValueError, IndexError):
        return None
    waits: dict[int, tuple[float, int]] | None = {}
    for t in tids:
        if not t.isdigit():
            continue
        try:
            _, wait_ns, runs = (base / "task" / t / "schedstat").read_text().split()[:3]
            waits[int(t)] = (int(wait_ns) / 1e9, int(runs))
        except FileNotFoundError:
            if not (base / "task" / t).exists():
                continue  # the thread ended between listing and reading
            waits = None  # a kernel without schedstat
            break
        except (OSError, ValueError):
            continue
    return cpu_s, waits


def read_machine(proc: Path = Path("/proc")) -> tuple[float, float] | None:
    """(busy, total) jiffies of all cores since boot, from ``/proc/stat``; None if unreadable."""
    try:
        first = (proc / "stat").read_text().splitlines()[0].split()
        vals = [int(v) for v in first[1:9]]  # user nice system idle iowait irq softirq steal
    except (OSError, ValueError, IndexError):
        return None
    total = float(sum(vals))
    return total - vals[3] - vals[4], total


def describe(procs: dict[str, dict], busy_pct: float | None, cores: int,
             short: str | None) -> str:
    """The one line the operator reads."""
    pc = "" if busy_pct is None else f"; the PC is {busy_pct:.0f} % busy ({cores} cores)"
    if short is not None:
        p = procs[short]
        return (f"{short} is short of CPU: it waited for a core {p['wait_pct']:.0f} % of the "
                f"time (using {p['cpu_pct']:.0f} % of a core){pc}")
    if not procs:
        return "no process of the cell measured" + pc
    top = max(procs, key=lambda n: procs[n]["cpu_pct"])
    return f"no process short of CPU; most CPU: {top} {procs[top]['cpu_pct']:.0f} % of a core{pc}"


class CpuWatch:
    """Samples the cell's processes every ``interval_s``; :meth:`status` is the last interval's
    figures (any thread). ``pids`` is called on the watch's thread and returns the processes
    by name (a None pid: not running now)."""

    def __init__(self, pids: Callable[[], dict[str, int | None]], *,
                 interval_s: float = INTERVAL_S, proc: Path = Path("/proc"),
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.pids = pids
        self.interval_s = float(interval_s)
        self.proc = proc
        self.clock = clock
        self.cores = os.cpu_count() or 1
        self._prev: dict[int, tuple[float, dict[int, float] | None] | None] = {}
        self._prev_t: float | None = None
        self._prev_machine: tuple[float, float] | None = None
        self._status: dict | None = None
        self._max_wait: dict[str, float] = {}
        self.samples = 0  # intervals measured
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ sampling
    def sample(self) -> dict | None:
        """One sample; the figures since the previous one (None at the first)."""
        try:
            named = {n: p for n, p in self.pids().items() if isinstance(p, int) and p > 0}
        except Exception:  # a device mid-reconnect: its pid next time
            named = {}
        now = self.clock()
        cur = {pid: read_process(pid, self.proc) for pid in set(named.values())}
        machine = read_machine(self.proc)
        prev, prev_t, prev_m = self._prev, self._prev_t, self._prev_machine
        self._prev, self._prev_t, self._prev_machine = cur, now, machine
        if prev_t is None or now <= prev_t:
            return None
        dt = now - prev_t
        procs: dict[str, dict] = {}
        for name, pid in named.items():
            before, after = prev.get(pid), cur.get(pid)
            if before is None or after is None:
                continue  # new this interval (a reconnect's new process) or gone: next time
            wait: float | None = None
            runs = 0
            if before[1] is not None and after[1] is not None:
                # live threads only (an ended thread's waiting goes with it); a thread started
                # meanwhile: all of its waiting
                wait = 0.0
                for tid, (w, n) in after[1].items():
                    w0, n0 = before[1].get(tid, (0.0, 0))
                    wait += max(0.0, w - w0)
                    runs += max(0, n - n0)
            procs[name] = {
                "pid": pid, "cpu_pct": round(100.0 * max(0.0, after[0] - before[0]) / dt, 1),
                "wait_pct": None if wait is None else round(100.0 * wait / dt, 1),
                # how long a thread of it waited for a core each time it was run, on average
                "wait_ms_per_run": (None if wait is None or runs == 0
                                    else round(1000.0 * wait / runs, 3))}
        busy = None
        if machine is not None and prev_m is not None and machine[1] > prev_m[1]:
            busy = round(100.0 * (machine[0] - prev_m[0]) / (machine[1] - prev_m[1]), 1)
        waits = {n: p["wait_pct"] for n, p in procs.items() if p["wait_pct"] is not None}
        short = max(waits, key=waits.get) if waits else None
        if short is not None and (waits[short] < SHORT_WAIT_PCT or busy is None
                                  or busy < SHORT_BUSY_PCT):
            short = None
        self.samples += 1
        st = {"sample": self.samples, "interval_s": round(dt, 2), "processes": procs,
              "busy_pct": busy,
              "cores": self.cores, "short": short,
              "text": describe(procs, busy, self.cores, short)}
        with self._lock:
            self._status = st
            for n, w in waits.items():
                self._max_wait[n] = max(self._max_wait.get(n, 0.0), w)
        return st

    def status(self) -> dict | None:
        """The last interval's figures (None before the second sample)."""
        with self._lock:
            return self._status

    def summary(self) -> dict:
        """For the run's summary: the last figures and, per process, the most it waited for a
        core in any interval."""
        with self._lock:
            return {"last": self._status, "max_wait_pct": dict(self._max_wait),
                    "interval_s": self.interval_s}

    # ------------------------------------------------------------------ the thread
    def start(self) -> CpuWatch:
        self.sample()
        self._thread = threading.Thread(target=self._run, name="cpu-watch", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.sample()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)


def _pid_of(dev: Any) -> int | None:
    pid = getattr(getattr(dev, "inner", dev), "pid", None)
    return pid if isinstance(pid, int) else None


def cell_processes(controller: Any, learner: Any = None) -> Callable[[], dict[str, int | None]]:
    """The ``pids`` callable for a session: the controller, the perception worker (when the
    tracker runs in a process), the robot driver's interface processes, a retraining."""
    me = os.getpid()

    def pids() -> dict[str, int | None]:
        out: dict[str, int | None] = {"controller": me, "perception": _pid_of(controller.tracker)}
        robot = getattr(controller.robot, "inner", controller.robot)
        procs = getattr(robot, "process_ids", None)
        if callable(procs):
            out.update(procs())
        job = getattr(learner, "job", None) if learner is not None else None
        out["retraining"] = _pid_of(job) if job is not None else None
        return out

    return pids
