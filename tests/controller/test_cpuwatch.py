"""The CPU watch (runtime/controller/cpuwatch.py): which process of the cell is short of CPU.

On a made-up /proc the figures are exact; on the real one, CPU burnt by a thread (counted in
its own CPU time) shows in its process's use, and two processes pinned to one core each wait
for it while the other runs (a count of CPU seconds, not a rate: any load only adds waiting).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from pathlib import Path

import pytest

from runtime.controller.cpuwatch import _CLK_TCK, CpuWatch
from runtime.hmi.status import format_status


class FakeProc:
    """A /proc with processes (their CPU time) and threads (their waiting) the test sets."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.jiffies = [0] * 8

    def process(self, pid: int, cpu_s: float, waits: dict[int, float] | None) -> None:
        """``waits``: per thread id the seconds waited (None: a kernel without schedstat)."""
        d = self.root / str(pid)
        (d / "task").mkdir(parents=True, exist_ok=True)
        ticks = round(cpu_s * _CLK_TCK)
        (d / "stat").write_text(f"{pid} (python x) S " + " ".join(
            ["0"] * 10 + [str(ticks - ticks // 4), str(ticks // 4)] + ["0"] * 30))
        for tid, w in (waits or {0: None}).items():
            if tid == 0:
                (d / "task" / str(pid)).mkdir(exist_ok=True)  # a thread without schedstat
                continue
            (d / "task" / str(tid)).mkdir(exist_ok=True)
            runs = round(w * 1e4)  # each run after a wait of 0.1 ms
            (d / "task" / str(tid) / "schedstat").write_text(f"123 {int(w * 1e9)} {runs}\n")

    def gone(self, pid: int, tid: int | None = None) -> None:
        import shutil

        shutil.rmtree(self.root / str(pid) / ("task/" + str(tid) if tid else ""))

    def machine(self, busy: int, idle: int) -> None:
        self.jiffies[0] += busy
        self.jiffies[3] += idle
        (self.root / "stat").write_text("cpu  " + " ".join(map(str, self.jiffies)) + "\n")


@pytest.fixture
def fake(tmp_path):
    return FakeProc(tmp_path)


def test_use_and_waiting_per_process_over_the_interval(fake):
    t = [0.0]
    pids = {"controller": 10, "perception": 20, "rtde_receiver": 30}
    w = CpuWatch(lambda: dict(pids), proc=fake.root, clock=lambda: t[0])
    fake.process(10, 5.0, {10: 1.0})
    fake.process(20, 9.0, {20: 2.0, 21: 0.5})
    fake.process(30, 0.5, {30: 0.1})
    fake.machine(100, 100)
    assert w.sample() is None and w.status() is None  # one sample: no interval yet
    t[0] = 2.0
    fake.process(10, 5.4, {10: 1.1})  # 0.4 s CPU, 0.1 s waited in 2 s
    # three threads: 0.6 + 0.2 s waited, and one started meanwhile (all of its 0.1 s)
    fake.process(20, 10.7, {20: 2.6, 21: 0.7, 22: 0.1})
    fake.process(30, 0.6, {30: 0.1})
    fake.machine(190, 10)
    st = w.sample()
    p = st["processes"]
    assert p["controller"] == {"pid": 10, "cpu_pct": 20.0, "wait_pct": 5.0,
                               "wait_ms_per_run": 0.1}
    assert p["perception"] == {"pid": 20, "cpu_pct": 85.0, "wait_pct": 45.0,
                               "wait_ms_per_run": 0.1}
    assert p["rtde_receiver"] == {"pid": 30, "cpu_pct": 5.0, "wait_pct": 0.0,
                                  "wait_ms_per_run": None}  # not run at all
    assert st["busy_pct"] == 95.0 and st["interval_s"] == 2.0
    assert st["short"] == "perception"
    assert st["text"].startswith("perception is short of CPU: it waited for a core 45 %")
    assert "95 % busy" in st["text"]
    assert w.status() is st

    # the receiver reconnected (a new process): left out for one interval, then measured;
    # a process that ended is left out; a thread that ended takes its waiting with it, not
    # its CPU (the process's own count keeps it)
    t[0] = 4.0
    pids["rtde_receiver"] = 31
    fake.process(31, 0.01, {31: 0.0})
    fake.gone(20, 21)
    fake.process(20, 10.8, {20: 2.6, 22: 0.1})
    fake.process(10, 5.45, {10: 1.1})
    fake.machine(10, 190)
    st = w.sample()
    assert "rtde_receiver" not in st["processes"]
    assert st["processes"]["perception"]["cpu_pct"] == 5.0
    assert st["processes"]["perception"]["wait_pct"] == 0.0
    assert st["short"] is None  # nobody waited
    assert st["text"].startswith("no process short of CPU; most CPU: perception 5 %")
    t[0] = 6.0
    fake.process(31, 0.21, {31: 0.6})
    fake.gone(10)
    fake.machine(100, 100)  # half busy: waiting 30 % is each wake-up's latency, not short
    st = w.sample()
    assert st["processes"]["rtde_receiver"] == {"pid": 31, "cpu_pct": 10.0, "wait_pct": 30.0,
                                                "wait_ms_per_run": 0.1}
    assert "controller" not in st["processes"]
    assert st["busy_pct"] == 50.0 and st["short"] is None
    assert w.summary()["max_wait_pct"]["perception"] == 45.0


def test_without_schedstat_the_use_only(fake):
    t = [0.0]
    w = CpuWatch(lambda: {"controller": 10, "perception": None}, proc=fake.root,
                 clock=lambda: t[0])
    fake.process(10, 1.0, None)
    w.sample()
    t[0] = 2.0
    fake.process(10, 2.0, None)
    st = w.sample()
    assert st["processes"] == {"controller": {"pid": 10, "cpu_pct": 50.0, "wait_pct": None,
                                              "wait_ms_per_run": None}}
    assert st["short"] is None and st["busy_pct"] is None  # no /proc/stat here
    assert "perception" not in st["processes"]  # not running now


def test_cpu_burnt_by_a_thread_shows_in_its_process():
    w = CpuWatch(lambda: {"controller": os.getpid()})
    w.sample()

    def burn() -> None:
        t0 = time.thread_time()
        while time.thread_time() - t0 < 0.3:
            pass

    th = threading.Thread(target=burn)
    th.start()
    th.join()
    st = w.sample()
    used_s = st["processes"]["controller"]["cpu_pct"] / 100.0 * st["interval_s"]
    assert used_s >= 0.28  # the burnt 0.3 s (its thread ended: the process's count keeps it)


def _spin(cpu: int, seconds: float, ready, go, done) -> None:
    os.sched_setaffinity(0, {cpu})
    ready.set()
    go.wait(30)
    t0 = time.process_time()
    while time.process_time() - t0 < seconds:
        pass
    done.set()
    time.sleep(30)  # stay for the watch's second sample (killed then)


def test_two_processes_on_one_core_wait_for_it():
    # Linux with schedstat, as the cell PC (without it wait_pct is None: the made-up /proc
    # test above)
    ctx = mp.get_context("fork")
    cpu = min(os.sched_getaffinity(0))
    go = ctx.Event()
    readies = [ctx.Event(), ctx.Event()]
    dones = [ctx.Event(), ctx.Event()]
    procs = [ctx.Process(target=_spin, args=(cpu, 0.4, r, go, d), daemon=True)
             for r, d in zip(readies, dones, strict=True)]
    for p in procs:
        p.start()
    try:
        for r in readies:
            assert r.wait(60)
        w = CpuWatch(lambda: {"a": procs[0].pid, "b": procs[1].pid})
        w.sample()
        go.set()
        for d in dones:
            assert d.wait(60)
        st = w.sample()
        for name in ("a", "b"):
            p = st["processes"][name]
            # its 0.4 s of CPU (to the clock tick of /proc/PID/stat, 10 ms, and the rounding)
            assert p["cpu_pct"] / 100 * st["interval_s"] >= 0.37
            # one core, two spinning processes: each waited while the other ran (most of
            # the other's 0.4 s; more if anything else ran on that core)
            assert p["wait_pct"] / 100 * st["interval_s"] >= 0.2
            assert p["wait_ms_per_run"] > 0
        # (whether either is named short also takes the whole PC's load: the made-up /proc
        # above tests that rule)
    finally:
        for p in procs:
            p.kill()
            p.join(10)


def test_the_status_line_names_it_beside_an_overload_warning():
    snap = {"t_s": 1.0, "state": "placing", "s": 1.0, "tasks_done": 1, "policy": "greedy",
            "warnings": {}, "timing": {"cpu": {"text": "perception is short of CPU: ..."}}}
    assert "CPU:" not in format_status(snap, width=1000)  # no warning: not on the line
    snap["warnings"] = {"overload_ticks": "the PC cannot keep up: 5 of the last 50 ticks"}
    assert "CPU: perception is short of CPU" in format_status(snap, width=1000)
