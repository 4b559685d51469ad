"""Sessions: how big an hour of the cell is, how fast it replays, what recording costs a tick.

    .venv/bin/python bench/replay.py [--hours 1.0] [--ticks 600] [--smoke]

- ``mb_per_cell_hour``: the session file (MCAP) of ``--hours`` of the simulated paper-real cell
  (random policy, virtual time), every device call plus the derived channels (the scene and
  the state at 10 Hz), per hour;
- ``replay_speed_x``: session seconds per wall second of the strict replay of that session
  through the controller, frame by frame (tick by tick, every call checked);
- ``shadow_speed_x``: the same for a shadow replay with the reactive policy;
- ``record_overhead_ms_p99``: what recording adds to the tick: two sessions of the simulated
  cell ticked in turn at the real-time loop's 10 Hz of wall time, one recording and one not
  (the writer's thread works between ticks, as it does live); the tick's p99 with recording
  minus without (both printed), in wall time and in the tick thread's CPU time
  (``record_overhead_cpu_ms_p99``: without the waits for a core, which on a loaded machine
  dominate the wall-time tail). The tick here includes handing the snapshot to the session
  file's channels.

Targets (README): replay >= 50x real time, <= 5 MB per cell hour, recording adds < 1 ms p99.
The last stdout line is one JSON object. ``--smoke`` (tests/bench: the code path, not the
figures): 1.2 cell minutes recorded, 20 overhead ticks.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


SMOKE_KEYS = ("cell_hours", "mb_per_cell_hour", "replay_speed_x", "replay_same_samples",
              "shadow_speed_x", "shadow_decisions", "record_overhead_ms_p99",
              "record_overhead_cpu_ms_p99")


def _session(cfg, out: Path, **kw):
    from runtime.controller.session import open_session

    return open_session(cfg, out=out, web=False, keyboard=False, autostart=True, **kw)


def record_hour(cfg, tmp: Path, hours: float) -> tuple[Path, float, float]:
    s = _session(cfg, tmp / "live", seed=7, max_tasks=None, record_streams=tmp / "rec")
    w0 = time.perf_counter()
    try:
        res = s.run(max_time_s=hours * 3600.0)
    finally:
        s.close()
    return tmp / "rec", res.virtual_s, time.perf_counter() - w0


def strict_replay(cfg, rec: Path, tmp: Path) -> tuple[float, float, bool]:
    s = _session(cfg, tmp / "rep", seed=7, max_tasks=None, backend="replay", streams=rec)
    w0 = time.perf_counter()
    try:
        res = s.run()
    finally:
        s.close()
    wall = time.perf_counter() - w0
    same = (tmp / "rep" / "samples.csv").read_text() == (tmp / "live" / "samples.csv").read_text()
    return res.virtual_s, wall, same and s.backend.streams.remaining == 0


def overhead(cfg, tmp: Path, ticks: int, period_s: float) -> dict:
    """Two sessions of the simulated cell ticked in turn every ``period_s`` of wall time (the
    real-time loop's 10 Hz), one recording and one not: the tick's wall time of each."""
    import numpy as np

    a = _session(cfg, tmp / "oa", seed=3, max_tasks=None, record_streams=tmp / "orec")
    b = _session(cfg, tmp / "ob", seed=3, max_tasks=None)
    try:
        runs = [[s, s.controller, s.controller.clock.now_s(), [], []] for s in (a, b)]
        due = time.perf_counter()
        for k in range(ticks):
            for r in (runs if k % 2 == 0 else runs[::-1]):  # who goes first, in turn
                s, ctl = r[0], r[1]
                r[2] += ctl.tick_s
                ctl.clock.sleep_until(r[2])
                t0, c0 = time.perf_counter(), time.thread_time()
                ctl.tick()
                s.feed.after_tick()  # the session file's channels (no sink on b)
                r[3].append(time.perf_counter() - t0)
                r[4].append(time.thread_time() - c0)
            due += period_s
            time.sleep(max(0.0, due - time.perf_counter()))
    finally:
        a.close()
        b.close()
    rec_ms = np.array(runs[0][3]) * 1e3
    plain_ms = np.array(runs[1][3]) * 1e3
    p99r, p99p = float(np.percentile(rec_ms, 99)), float(np.percentile(plain_ms, 99))
    cpu_r, cpu_p = (float(np.percentile(np.array(r[4]) * 1e3, 99)) for r in runs)
    return {"record_overhead_ms_p99": round(p99r - p99p, 3),
            "record_overhead_cpu_ms_p99": round(cpu_r - cpu_p, 3),
            "tick_cpu_ms_p99_recording": round(cpu_r, 3), "tick_cpu_ms_p99_plain": round(cpu_p, 3),
            "tick_ms_p99_recording": round(p99r, 3), "tick_ms_p99_plain": round(p99p, 3),
            "tick_ms_p50_recording": round(float(np.median(rec_ms)), 3),
            "tick_ms_p50_plain": round(float(np.median(plain_ms)), 3),
            "overhead_ticks": ticks}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", type=float, default=1.0, help="simulated cell hours recorded")
    p.add_argument("--ticks", type=int, default=600, help="ticks of each session for the "
                   "overhead (in turn, at 10 Hz of wall time: 60 s)")
    p.add_argument("--smoke", action="store_true", help="1.2 cell minutes, 20 ticks")
    args = p.parse_args(argv)
    if args.smoke:
        args.hours, args.ticks = 0.02, 20

    from runtime.config import load_scenario
    from runtime.experiments.shadow import shadow_replay

    cfg = load_scenario("paper-real")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec, cell_s, rec_wall = record_hour(cfg, tmp, args.hours)
        size = (rec / "session.mcap").stat().st_size
        rep_s, rep_wall, same = strict_replay(cfg, rec, tmp)
        w0 = time.perf_counter()
        sh = shadow_replay(rec, "reactive", out=tmp / "shadow")
        sh_wall = time.perf_counter() - w0
        ov = overhead(cfg, tmp, args.ticks, 0.1)
    out = {
        "cell_hours": round(cell_s / 3600.0, 3),
        "mb_per_cell_hour": round(size / 1e6 / (cell_s / 3600.0), 3),
        "session_bytes": size,
        "record_wall_s": round(rec_wall, 2),
        "replay_speed_x": round(rep_s / rep_wall, 1),
        "replay_same_samples": same,
        "shadow_speed_x": round(sh.session_s / sh_wall, 1),
        "shadow_decisions": len(sh.decisions),
        "shadow_agreement": sh.agreement,
        **ov,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
