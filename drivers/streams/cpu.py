"""``/cell/cpu``: per process of the cell its CPU use and time waited for a core, and the PC's
load, one message per sample of the controller's CPU watch (every 2 s of wall time, a
real-time session only; runtime/controller/cpuwatch.py): so that a session file shows, beside
an overload warning, which process was short of CPU. Wall-clock measurements of the PC that
ran the session; a replay does not make them. Nothing here imports ``runtime``."""

from __future__ import annotations

TOPIC = "/cell/cpu"


def cpu_message(t_s: float | None, cpu: dict) -> dict:
    """The message for one sample (``cpu``: the watch's status) at cell time ``t_s``."""
    return {
        "t_s": t_s, "sample": cpu.get("sample"), "interval_s": cpu.get("interval_s"),
        "busy_pct": cpu.get("busy_pct"), "cores": cpu.get("cores"), "short": cpu.get("short"),
        "text": cpu.get("text"),
        "processes": {name: {"pid": p.get("pid"), "cpu_pct": p.get("cpu_pct"),
                             "wait_pct": p.get("wait_pct"),
                             "wait_ms_per_run": p.get("wait_ms_per_run")}
                      for name, p in (cpu.get("processes") or {}).items()},
    }
