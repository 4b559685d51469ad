"""Nothing lost, whatever the input and whenever the crash (issue 29): crash points, fuzzed
inputs, concurrent registry operations, and the recorder's fsync schedule on the tick.

    nice -n 10 .venv/bin/python bench/faults.py [--points 400] [--all] [--fuzz 10000]
        [--ops 200] [--cell-s 60] [--seed 29] [--smoke]

- **crash points** (tests/faults/harness.py): a forked child writes a data set, a session
  file, a model registry and a calibration file through the real writers and is SIGKILLed
  after exactly N bytes; ``--points`` byte offsets per writer drawn without replacement
  (seeded), ``--all`` every byte offset. Each is reopened and loaded: ``unreadable_after_
  crash`` counts those that did not load as they must (a record written whole missing, a
  raw exception, something set aside without saying so); ``rows_lost_max`` the most records
  started (a first byte written) and not loaded at one crash point: the record being written.
- **fuzz cases** (tests/faults/fuzzing.py): ``--fuzz`` mutated inputs in all, spread over the
  eight loaders, seeded; ``raw_exceptions`` those that ended in anything but a valid object
  or the project's error naming the file and the field; ``hangs`` those that took more than
  ``HANG_S`` (an alarm).
- **registry**: two processes promote and roll back at random on one registry at once
  (``--ops`` each, the window between the state read and the change written widened);
  ``registry_inconsistent``: records of the log that contradict the state it replays to.
- **the recorder on the tick**: the controller's loop in real time (pace 1) on the simulated
  cell for ``--cell-s`` seconds, recording the data set and the session file as ``hrc-cell
  run`` does, with the station's default ``[recording] at_risk_s`` (1 s: each fsynced every
  0.5 s off the tick); ``fsync_tick_cost_ms_p99``: the p99 over ticks of the (wall) time the
  tick spent in the recorders (rows, events, the session's calls and hand-over), beside the
  same without the schedule (``tick_record_ms_p99_no_fsync``: at_risk_s = 60) and the tick
  thread's CPU time there (``tick_record_cpu_ms_p99``: what the machine's load does not
  change); ``power_cut_at_risk_s``: the longest any sample or message waited to be on disk
  (the write to the end of the fsync that covered it), measured.

The last stdout line is one JSON object. ``--smoke``: a handful of each (tests/bench).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from hypothesis import HealthCheck, Phase, given, seed, settings  # noqa: E402

from tests.faults import fuzzing, harness  # noqa: E402

SMOKE_KEYS = ("crash_points", "unreadable_after_crash", "rows_lost_max", "fuzz_cases",
              "raw_exceptions", "hangs", "registry_concurrent_ops", "registry_inconsistent",
              "fsync_tick_cost_ms_p99", "power_cut_at_risk_s")
HANG_S = 20.0


def scratch() -> Path:
    """A directory in memory when there is one (the crash points' fsyncs cost nothing there;
    what a killed process leaves is the same)."""
    shm = Path("/dev/shm")
    base = shm if shm.is_dir() and os.access(shm, os.W_OK) else None
    return Path(tempfile.mkdtemp(prefix="hrc-faults-", dir=base))


def crash_points(base: Path, points: int | None, seed: int, say) -> dict:
    outs = []
    per = {}
    for w in harness.default_workloads(base):
        t0 = time.perf_counter()
        o = harness.sweep(w, base, count=points, seed=seed)
        per[w.name] = len(o)
        bad = [x for x in o if x.problems]
        say(f"{w.name}: {len(o)} crash points, {len(bad)} not loading as they must, "
            f"{time.perf_counter() - t0:.1f} s")
        for x in bad[:3]:
            say(f"  at byte {x.kill_at}: {x.problems}")
        outs += o
    return {"crash_points": len(outs),
            "unreadable_after_crash": sum(1 for o in outs if o.problems),
            "rows_lost_max": max((o.lost for o in outs), default=0),
            "crash_points_by_writer": per}


def fuzz(base: Path, total: int, seed_: int, say) -> dict:
    b = fuzzing.make_bases(base / "fuzz")
    strat = fuzzing.strategies(b)
    n_each = max(1, total // len(fuzzing.TARGETS))
    cases = raw = hangs = 0
    examples: list[str] = []
    for i, target in enumerate(fuzzing.TARGETS):
        strategy, check = strat[target]
        counts = {"n": 0, "raw": 0, "hang": 0}
        run = _fuzz_run(b, target, strategy, check, counts, examples, n_each, seed_ * 100 + i)
        t0 = time.perf_counter()
        run()
        say(f"fuzz {target}: {counts['n']} cases, {counts['raw']} raw exceptions, "
            f"{counts['hang']} hangs, {time.perf_counter() - t0:.1f} s")
        cases += counts["n"]
        raw += counts["raw"]
        hangs += counts["hang"]
    for e in examples:
        say("  " + e[:300])
    return {"fuzz_cases": cases, "raw_exceptions": raw, "hangs": hangs}


def _fuzz_run(b, target: str, strategy, check, counts: dict, examples: list, n: int,
              case_seed: int):
    """One target's Hypothesis run: every case counted, a raw exception or a hang tallied
    (not stopping the run)."""

    @seed(case_seed)  # seeded, each target its own
    @settings(max_examples=n, deadline=None, database=None,
              suppress_health_check=list(HealthCheck), phases=[Phase.generate])
    @given(strategy)
    def run(data: bytes) -> None:
        counts["n"] += 1
        try:
            fuzzing.bounded(lambda: check(b, data), HANG_S)
        except fuzzing.Hang:
            counts["hang"] += 1
        except fuzzing.RawException as e:
            counts["raw"] += 1
            if len(examples) < 5:
                examples.append(f"{target}: {e}")

    return run


def registry(base: Path, ops: int) -> dict:
    from runtime.config import load_scenario
    from runtime.learning.registry import Registry

    cfg = load_scenario("paper-real")
    d = base / "race"
    d.mkdir()
    reg = Registry.create(d / "reg", cfg)
    src = harness.RegistryWorkload(cfg, d / "src").src
    for _ in range(3):
        reg.add(src, by="bench")
    reg.promote("m0001", by="bench")
    done = harness.run_concurrent_registry_ops(reg.root, ops)
    log = Registry(reg.root).log()
    return {"registry_concurrent_ops": done,
            "registry_inconsistent": len(harness.replay_errors(log))}


def recorder_on_the_tick(base: Path, cell_s: float, at_risk_s: float) -> dict:
    """The real-time loop on the simulated cell, recording: the recorders' time per tick."""
    from runtime.config import load_scenario
    from runtime.controller.session import open_session
    from runtime.controller.settings import RecordingSettings, StationConfig

    station = replace(StationConfig(), recording=RecordingSettings(at_risk_s=at_risk_s))
    d = base / f"cell-{at_risk_s:g}"
    s = open_session(load_scenario("paper-real"), station, out=d / "data",
                     record_streams=d / "session", web=False, keyboard=False, autostart=True)
    spent = [0.0, 0.0]  # wall, this thread's CPU
    per_tick: list[float] = []
    per_tick_cpu: list[float] = []

    def timed(obj, name: str) -> None:
        fn = getattr(obj, name)

        def wrapper(*a, **kw):
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*a, **kw)
            finally:
                spent[0] += time.perf_counter() - t0
                spent[1] += time.thread_time() - c0
        setattr(obj, name, wrapper)

    rec, streams = s.recorder, s.backend.streams
    for obj, name in ((rec, "sample"), (rec, "event"), (streams, "_write"),
                      (streams, "_push")):
        timed(obj, name)

    def on_tick() -> None:
        per_tick.append(spent[0])
        per_tick_cpu.append(spent[1])
        spent[0] = spent[1] = 0.0

    try:
        s.run(pace=1.0, max_time_s=cell_s, on_tick=on_tick)
    finally:
        s.close()
    sink = streams.sink
    ms = np.asarray(per_tick) * 1e3
    fs = np.asarray(rec.syncer.fsync_s + sink.fsync_s) * 1e3
    cpu = np.asarray(per_tick_cpu) * 1e3
    return {"ticks": len(per_tick), "tick_record_ms_p99": float(np.percentile(ms, 99)),
            "tick_record_cpu_ms_p99": float(np.percentile(cpu, 99)),
            "tick_record_ms_max": float(ms.max()),
            "fsync_ms_p99": float(np.percentile(fs, 99)) if fs.size else 0.0,
            "fsyncs": int(fs.size), "rows": rec.rows,
            "at_risk_s": max(rec.syncer.max_at_risk_s, sink.max_at_risk_s)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=400, help="crash points per writer")
    ap.add_argument("--all", action="store_true", help="every byte offset of every writer")
    ap.add_argument("--fuzz", type=int, default=10000, help="fuzzed inputs in all")
    ap.add_argument("--ops", type=int, default=200, help="registry operations per process")
    ap.add_argument("--cell-s", type=float, default=60.0, help="seconds of the real-time cell")
    ap.add_argument("--seed", type=int, default=29)
    ap.add_argument("--smoke", action="store_true", help="a handful of each")
    a = ap.parse_args()
    if a.smoke:
        a.points, a.all, a.fuzz, a.ops, a.cell_s = 6, False, 40, 15, 2.0

    def say(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    base = scratch()
    try:
        out: dict = {"seed": a.seed}
        out.update(crash_points(base, None if a.all else a.points, a.seed, say))
        out.update(fuzz(base, a.fuzz, a.seed, say))
        out.update(registry(base, a.ops))
        say(f"registry: {out['registry_concurrent_ops']} operations from two processes, "
            f"{out['registry_inconsistent']} inconsistent records")
        cell_dir = Path(tempfile.mkdtemp(prefix="hrc-faults-cell-"))  # a real disk: fsyncs
        try:
            on = recorder_on_the_tick(cell_dir, a.cell_s, 1.0)
            off = recorder_on_the_tick(cell_dir, a.cell_s, 60.0)
        finally:
            shutil.rmtree(cell_dir, ignore_errors=True)
        say(f"the recorder on the tick: {on}; without the schedule: {off}")
        out.update({"fsync_tick_cost_ms_p99": round(on["tick_record_ms_p99"], 3),
                    "tick_record_ms_p99_no_fsync": round(off["tick_record_ms_p99"], 3),
                    "tick_record_cpu_ms_p99": round(on["tick_record_cpu_ms_p99"], 3),
                    "tick_record_cpu_ms_p99_no_fsync": round(off["tick_record_cpu_ms_p99"], 3),
                    "tick_record_ms_max": round(on["tick_record_ms_max"], 3),
                    "fsync_ms_p99": round(on["fsync_ms_p99"], 3),
                    "fsyncs": on["fsyncs"], "cell_ticks": on["ticks"],
                    "power_cut_at_risk_s": round(on["at_risk_s"], 3),
                    "at_risk_s_setting": 1.0})
    finally:
        shutil.rmtree(base, ignore_errors=True)
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
