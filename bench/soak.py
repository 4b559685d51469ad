"""Soak test of the cell controller: an 8-hour shift in virtual time on the sim backend, with
faults injected at random, recording as `hrc-cell run` does.

    .venv/bin/python bench/soak.py [--hours 8] [--seed 0] [--out DIR] [--policy random] [--smoke]

Faults (each kind arrives as a Poisson process, mean interval in minutes of cell time, and
is cleared the way an operator or the cell would clear it):

- protective stop: released after U(3, 20) s (the pendant), acknowledged U(1, 8) s later;
- emergency stop: released after U(10, 40) s, acknowledged U(2, 10) s later;
- connection drop: the link refuses reconnection for U(0.5, 8) s;
- lost human: the tracker sees nobody for U(1, 30) s;
- button bounce: the operator's next press bounces 1-4 extra times, 2-20 ms apart;
- operator pause: resumed after U(5, 60) s.

It then reads the dataset back from disk and counts the samples the transition log says must
be there (``runtime.controller.audit``), and checks that within each run the samples are
exactly 0.1 s apart. Prints ONE JSON object as the last line of stdout:
``virtual_hours``, ``tasks``, ``samples_expected``, ``samples_recorded``, ``samples_lost``,
``rss_growth_pct`` (peak resident memory at the end vs after the first virtual hour, or the
first third of a shorter shift),
``realtime_factor`` (virtual / wall time), the faults injected and the pauses seen.
Targets: no sample lost, memory growth < 5 %, at least 100x faster than real time.
``--smoke`` (tests/bench: the code path, not the figures): a half-hour shift, faults 20x as
often (so that each kind is likely to occur).
"""

from __future__ import annotations

import argparse
import heapq
import json
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MEAN_INTERVAL_MIN = {"protective_stop": 20.0, "emergency_stop": 90.0, "connection_drop": 30.0,
                     "lost_human": 15.0, "button_bounce": 5.0, "operator_pause": 45.0}


SMOKE_KEYS = ("virtual_hours", "tasks", "samples_expected", "samples_recorded", "samples_lost",
              "sample_spacing_errors", "rss_growth_pct", "realtime_factor", "faults_injected",
              "pauses_by_reason", "controller_faults")


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


class FaultInjector:
    """Injects and clears faults on the SimCell (and acknowledges as the operator)."""

    def __init__(self, session, seed: int, often: float = 1.0) -> None:
        import numpy as np

        self.s = session
        self.ctl = session.controller
        self.cell = session.backend.sim
        self.rng = np.random.default_rng(seed)
        self.pending: list[tuple[float, int, str]] = []
        self._n = 0
        self.active: set[str] = set()
        self.counts = {k: 0 for k in MEAN_INTERVAL_MIN}
        self.p = {k: often * self.ctl.tick_s / (m * 60.0) for k, m in MEAN_INTERVAL_MIN.items()}

    def _later(self, dt: float, action: str) -> None:
        self._n += 1
        heapq.heappush(self.pending, (self.ctl.now_s + dt, self._n, action))

    def on_tick(self) -> None:
        ctl, cell, u = self.ctl, self.cell, self.rng.uniform
        now = ctl.now_s
        while self.pending and self.pending[0][0] <= now:
            _, _, action = heapq.heappop(self.pending)
            if action == "release_pstop":
                cell.release_protective_stop()
                self._later(u(1, 8), "ack_pstop")
            elif action == "ack_pstop":
                ctl.command("ack", "soak operator")
                self.active.discard("protective_stop")
            elif action == "release_estop":
                cell.release_emergency_stop()
                self._later(u(2, 10), "ack_estop")
            elif action == "ack_estop":
                ctl.command("ack", "soak operator")
                self.active.discard("emergency_stop")
            elif action == "human_back":
                cell.hide_human(False)
                self.active.discard("lost_human")
            elif action == "link_ok":
                self.active.discard("connection_drop")
            elif action == "resume":
                ctl.command("resume", "soak operator")
                self.active.discard("operator_pause")
        if ctl.state not in ("picking", "selecting", "placing", "waiting_for_boxes", "homing"):
            return
        r = self.rng.random(len(self.p))
        for (kind, p), x in zip(self.p.items(), r, strict=True):
            if x >= p or kind in self.active:
                continue
            # one stop at a time, as on a real cell
            if kind in ("protective_stop", "emergency_stop") and \
                    self.active & {"protective_stop", "emergency_stop"}:
                continue
            self.counts[kind] += 1
            if kind == "protective_stop":
                self.active.add(kind)
                cell.inject_protective_stop()
                self._later(u(3, 20), "release_pstop")
            elif kind == "emergency_stop":
                self.active.add(kind)
                cell.inject_emergency_stop()
                self._later(u(10, 40), "release_estop")
            elif kind == "connection_drop":
                self.active.add(kind)
                down = u(0.5, 8)
                cell.drop_connection(down_s=down)
                self._later(down, "link_ok")
            elif kind == "lost_human":
                self.active.add(kind)
                cell.hide_human(True)
                self._later(u(1, 30), "human_back")
            elif kind == "button_bounce":
                cell.inject_button_bounce(int(self.rng.integers(1, 5)), u(0.002, 0.02))
            elif kind == "operator_pause":
                self.active.add(kind)
                ctl.command("pause", "soak operator")
                self._later(u(5, 60), "resume")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default="paper-real")
    ap.add_argument("--policy", default="random", help="random (collect mode) or an execute "
                    "policy; greedy/monte-carlo need --model")
    ap.add_argument("--model")
    ap.add_argument("--out", help="keep the dataset here (default: a temporary directory)")
    ap.add_argument("--smoke", action="store_true", help="0.5 h, faults 20x as often")
    args = ap.parse_args(argv)
    if args.smoke:
        args.hours = 0.5

    from runtime.config import load_scenario
    from runtime.controller.audit import expected_samples
    from runtime.controller.session import open_session
    from runtime.dataset import load_dataset, read_events

    cfg = load_scenario(args.scenario)
    tmp = None
    if args.out:
        out = Path(args.out)
    else:
        tmp = tempfile.mkdtemp(prefix="hrc-soak-")
        out = Path(tmp) / "data"
    mode = "collect" if args.policy == "random" else "execute"
    s = open_session(cfg, backend="sim", mode=mode, policy=args.policy, model_dir=args.model,
                     out=out, seed=args.seed, web=False, keyboard=False, autostart=True)
    ctl = s.controller
    inj = FaultInjector(s, args.seed + 1, often=20.0 if args.smoke else 1.0)
    marks: dict[str, float] = {}
    hour_s = 3600.0
    ref_s = min(hour_s, args.hours * hour_s / 3.0)  # the memory reference mark
    t0 = ctl.now_s

    def on_tick() -> None:
        inj.on_tick()
        if "peak_1h_mb" not in marks and ctl.now_s - t0 >= ref_s:
            marks["peak_1h_mb"] = peak_rss_mb()
            marks["rss_1h_mb"] = rss_mb()

    w0 = time.perf_counter()
    try:
        res = s.run(max_time_s=args.hours * hour_s, on_tick=on_tick)
    finally:
        s.close()
    wall = time.perf_counter() - w0
    peak_end, rss_end = peak_rss_mb(), rss_mb()
    ev = read_events(out)
    ds = load_dataset(out)
    expected = expected_samples(ev, ctl.tick_s, ctl.sample_every)
    import numpy as np

    spacing_errors = 0  # within a run, samples must be exactly 0.1 s apart (no gap, no repeat)
    for r in np.unique(ds.run):
        d = np.diff(ds.t_s[ds.run == r])
        spacing_errors += int((np.abs(d - 0.1) > 1e-6).sum())
    pauses: dict[str, int] = {}
    for e in ev:
        if e["kind"] == "transition" and e["to"] == "paused":
            for reason in e["cause"].split(","):
                pauses[reason] = pauses.get(reason, 0) + 1
    faults = [e["reason"] for e in ev if e["kind"] == "fault"]
    peak_1h = marks.get("peak_1h_mb", float("nan"))
    result = {
        "virtual_hours": round(res.virtual_s / hour_s, 3),
        "tasks": ctl.tasks_done,
        "samples_expected": expected,
        "samples_recorded": len(ds),
        "samples_lost": expected - len(ds),
        "samples_counted_by_controller": ctl.samples,
        "sample_spacing_errors": spacing_errors,
        "rss_growth_pct": round(100.0 * (peak_end - peak_1h) / peak_1h, 3),
        "peak_rss_1h_mb": round(peak_1h, 1),
        "peak_rss_end_mb": round(peak_end, 1),
        "rss_1h_mb": round(marks.get("rss_1h_mb", float("nan")), 1),
        "rss_end_mb": round(rss_end, 1),
        "wall_s": round(wall, 1),
        "realtime_factor": round(res.virtual_s / wall, 1),
        "faults_injected": inj.counts,
        "pauses_by_reason": pauses,
        "controller_faults": len(faults),
        "final_state": res.final_state,
        "policy": args.policy,
        "seed": args.seed,
    }
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
