"""RTDE figures of the UR driver against the controller emulator (real ur_rtde client).

    .venv/bin/python bench/rtde.py [--seconds 5] [--moves 40] [--smoke]

Starts the emulator (e-Series, 500 Hz) in its own process on a free loopback address,
connects ``drivers.ur.URRobot`` and measures, while the arm moves back and forth:

- ``packages_per_s``: distinct RTDE packages the driver turned into readings, per second
  (the controller sends 500);
- ``latency_ms_p50`` / ``latency_ms_p99``: from the emulator's send (``time.monotonic`` just
  before the package is written to the socket) to the driver's reading of it (its ``t_s``),
  matched by controller timestamp; both processes share CLOCK_MONOTONIC;
- ``movel_roundtrip_ms`` (p50): a moveL command from ur_rtde's send to the controller's
  acknowledgement (done-with-command register), as the driver's worker measures it;
- ``movel_1mm_done_ms_p50``: from ``move_l()`` to ``motion_status()`` DONE for a 1 mm move
  (4 ms of motion at 0.25 m/s plus everything around it);
- ``driver_process_cpu_percent``: CPU of this process (ur_rtde's threads, the driver's reader,
  worker and watchdog, and this loop) per wall-clock second, in percent of one core.

The last line of stdout is one JSON object. ``--smoke`` (tests/bench: the code path, not the
figures): a 1 s window and 5 moves, the same emulator process and ur_rtde client.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from drivers.base import MotionState  # noqa: E402
from drivers.ur import URRobot, URRobotConfig  # noqa: E402
from sim_backends.ur_emulator.process import EmulatorProcess, free_loopback_host  # noqa: E402

SMOKE_KEYS = ("packages_per_s", "latency_ms_p50", "latency_ms_p99", "movel_roundtrip_ms",
              "movel_1mm_done_ms_p50", "emulator_sent_per_s", "driver_process_cpu_percent",
              "connect_s", "moves_done")


def free_host() -> str:
    return free_loopback_host(60 + os.getpid() % 40)


def pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q)) if len(values) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="stream measurement window")
    ap.add_argument("--moves", type=int, default=40, help="1 mm moveL commands to time")
    ap.add_argument("--smoke", action="store_true", help="1 s window, 5 moves")
    args = ap.parse_args()
    if args.smoke:
        args.seconds, args.moves = 1.0, 5

    host = free_host()
    with EmulatorProcess(host, extra_args=["--history-s", str(args.seconds + 20)]) as emu:
        robot = URRobot(URRobotConfig(host=host, keep_readings=int(600 * (args.seconds + 5))))
        t0 = time.monotonic()
        robot.connect()
        connect_s = time.monotonic() - t0
        try:
            # stream: the arm sweeps back and forth so that every package differs
            start_ts = robot.read_latest().controller_time_s
            t_end = time.monotonic() + args.seconds
            y = 0.15
            w_start = time.monotonic()
            cpu0 = time.process_time()
            while time.monotonic() < t_end:
                robot.move_l([0.6, y, 0.2, 3.14159, 0.0, 0.0], 0.25, 1.2)
                while robot.motion_status().state is MotionState.MOVING and \
                        time.monotonic() < t_end:
                    time.sleep(0.005)
                y = -y
            w_end = time.monotonic()
            cpu_percent = (time.process_time() - cpu0) / (w_end - w_start) * 100
            readings = [r for r in robot.recent_readings()
                        if r.controller_time_s > start_ts and w_start <= r.t_s <= w_end]
            rows = {row["timestamp"]: row for row in emu.control.history(start_ts)}
            lat = [(r.t_s - rows[r.controller_time_s]["sent_monotonic_s"]) * 1e3
                   for r in readings if r.controller_time_s in rows
                   and rows[r.controller_time_s]["sent_monotonic_s"] is not None]
            sent = [row for row in rows.values() if row["sent_monotonic_s"] is not None
                    and w_start <= row["sent_monotonic_s"] <= w_end]
            window = w_end - w_start
            packages_per_s = len(readings) / window
            sent_per_s = len(sent) / window

            # moveL round trips: 1 mm moves back and forth
            robot.move_l([0.6, 0.0, 0.2, 3.14159, 0.0, 0.0], 0.25, 1.2)
            while robot.motion_status().state is MotionState.MOVING:
                time.sleep(0.005)
            ack, done = [], []
            for i in range(args.moves):
                target = [0.6, 0.001 * (i % 2), 0.2, 3.14159, 0.0, 0.0]
                t = time.monotonic()
                robot.move_l(target, 0.25, 1.2)
                while True:
                    st = robot.motion_status()
                    if st.state is not MotionState.MOVING:
                        break
                    time.sleep(0.0005)
                if st.state is MotionState.DONE:
                    done.append((time.monotonic() - t) * 1e3)
                    ack.append(robot.stats["last_command_roundtrip_s"] * 1e3)
            emu_stats = emu.control.status()["stats"]
        finally:
            robot.disconnect()

    out = {
        "packages_per_s": round(packages_per_s, 1),
        "latency_ms_p50": round(pct(lat, 50), 3),
        "latency_ms_p99": round(pct(lat, 99), 3),
        "movel_roundtrip_ms": round(statistics.median(ack), 3) if ack else None,
        "movel_1mm_done_ms_p50": round(statistics.median(done), 2) if done else None,
        "emulator_sent_per_s": round(sent_per_s, 1),
        "emulator_late_ticks_total": emu_stats["late_ticks"],
        "emulator_max_late_ms": round(emu_stats["max_late_ms"], 2),
        "driver_process_cpu_percent": round(cpu_percent, 1),
        "connect_s": round(connect_s, 3),
        "window_s": round(window, 2),
        "moves_done": len(done),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    print(f"driver saw {packages_per_s:.1f} packages/s of the {sent_per_s:.1f}/s the emulator "
          f"sent; latency p50 {out['latency_ms_p50']} ms, p99 {out['latency_ms_p99']} ms")
    print(f"moveL round trip p50 {out['movel_roundtrip_ms']} ms; 1 mm move to DONE p50 "
          f"{out['movel_1mm_done_ms_p50']} ms ({len(done)}/{args.moves} done)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
