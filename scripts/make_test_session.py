"""Regenerates the recorded session in tests/data/session-emulator-camera/ (the replay tests'
fixture): a real-time session of the fast test cell on the real backend, the real ur_rtde
client against the UR controller emulator (a separate process on a free 127.x address), the
human tracker (MediaPipe) playing a synthetic RealSense recording of a person walking, and the
operator's buttons on the UR digital inputs (pressed through the emulator).

    .venv/bin/python scripts/make_test_session.py [--out tests/data/session-emulator-camera]

Writes, in OUT: ``session.mcap`` (the session, small chunks so that a cut file keeps some),
``camera.db3`` (the RealSense recording, 320x240 at 3 fps, copied there by the recorder), and
``live/`` (the dataset the live run wrote: ``samples.csv``, ``events.jsonl``, what a strict
replay must reproduce). Takes ~30 s; only loopback addresses are used. Real time and threads:
two runs give different files (the replay of each is exact).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CELL = ROOT / "tests" / "controller" / "fast-cell.toml"
TASKS = 4
# (tick, digital input, on): the operator starts operation 0, then 1, then 2 (default_di)
PRESSES = ((3, 0, True), (8, 0, False), (40, 1, True), (45, 1, False), (75, 2, True),
           (80, 2, False))
CAMERA = dict(width=320, height=240, fps=3, frames=30)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "tests" / "data" / "session-emulator-camera"))
    args = p.parse_args(argv)
    for attempt in range(1, 4):  # a loaded machine can starve the RTDE link: try again
        ok, why = record(Path(args.out))
        print(f"attempt {attempt}: {why}", file=sys.stderr)
        if ok:
            return 0
    return 1


def record(out: Path) -> tuple[bool, str]:

    import drivers.streams.writer as writer
    from runtime.config import load_config
    from runtime.controller.session import open_session
    from runtime.controller.settings import parse_station
    from sim_backends.synthetic_camera import SyntheticCameraSpec, scene_frames, write_recording
    from sim_backends.ur_emulator.process import EmulatorProcess, free_loopback_host

    if out.exists():
        shutil.rmtree(out)
    writer.CHUNK_BYTES = 48 * 1024  # several chunks, for the tests of a cut file
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = SyntheticCameraSpec(width=CAMERA["width"], height=CAMERA["height"],
                                   fps=CAMERA["fps"])
        truth = write_recording(tmp / "walk.db3", scene_frames("walk", CAMERA["frames"],
                                                              CAMERA["fps"]), spec, seed=11,
                                write_truth=False, lead_in_frames=2, pace=True)
        truth.extrinsics.save(tmp / "camera_to_robot.json")
        cfg = load_config(CELL)
        emu = EmulatorProcess(free_loopback_host(91), scenario=str(CELL))
        emu.start()
        try:
            station = parse_station({
                "robot": {"host": emu.host, "connect_timeout_s": 3.0},
                "controller": {"robot_stale_s": 1.5},
                "perception": {"calibration": str(tmp / "camera_to_robot.json"),
                               "recording": str(tmp / "walk.db3")},
                "buttons": {"keyboard": False, "ur_di": True}}, "make_test_session", cfg)
            s = open_session(cfg, station, backend="real", mode="collect", max_tasks=TASKS,
                             seed=5, web=False, keyboard=False, autostart=True,
                             out=out / "live", record_streams=out)
            ctl = s.controller

            def operator() -> None:  # presses operation buttons wired to the UR's inputs
                for tick, di, on in PRESSES:
                    if ctl.ticks == tick:
                        emu.control.set_digital_input(di, on)

            try:
                res = s.run(on_tick=operator, max_time_s=60.0)
            finally:
                s.close()
        finally:
            emu.stop()
    from runtime.dataset import read_events

    bad = [e["kind"] for e in read_events(out / "live")
           if e["kind"] in ("fault", "connection_lost", "crash")]
    why = (f"{out}: {res.ticks} ticks, {s.controller.tasks_done} tasks, "
           f"{(out / 'session.mcap').stat().st_size} + {(out / 'camera.db3').stat().st_size} "
           f"bytes" + (f"; {', '.join(bad)}" if bad else ""))
    return s.controller.tasks_done == TASKS and not bad, why


if __name__ == "__main__":
    raise SystemExit(main())
