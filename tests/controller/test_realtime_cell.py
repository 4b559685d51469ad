"""The whole cell in real time, wired as bench/realtime_cell.py runs it, for about 30 s of wall
time: the real backend (the real ur_rtde client against the emulator process, the camera
tracker in its worker process playing a looping 30 fps recording of an operator going round
the areas, the operator's buttons on UR digital inputs), greedy with a trained model, stream
recording on, the web page open in headless Chromium. Checked: estimates arrive, every sample
the controller took is recorded, the page shows the controller's state. No timing is asserted
(bench/realtime_cell.py measures it, and counts the 10 Hz slots a late tick loses).

And the operator's overload warning: a tracker made slow on purpose (each pose estimate takes
0.7 s) makes the human estimate older than the scheduler accepts; the warning shows on the
status line and the web page and is recorded as an event."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from runtime.config import load_config
from runtime.controller.machine import CellMachine
from runtime.controller.session import open_session
from runtime.controller.settings import parse_station
from runtime.dataset import load_dataset, read_events

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

CELL = Path(__file__).with_name("fast-cell.toml")
BROWSER_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="module")
def round_recording(tmp_path_factory):
    """A 320x240 looping recording of the operator going round fast-cell's areas."""
    from sim_backends.synthetic_camera import (
        SyntheticCameraSpec,
        look_at,
        operator_round,
        write_recording,
    )

    cfg = load_config(CELL)
    d = tmp_path_factory.mktemp("round")
    rnd = operator_round([a.position_m for a in cfg.human.areas], dwell_s=1.0,
                         walk_speed_mps=1.2)
    truth = write_recording(d / "round.db3", rnd.frames, SyntheticCameraSpec(width=320,
                            height=240), T_base_camera=look_at([3.0, 0.0, 1.05],
                                                               [0.0, 0.0, 1.05]),
                            seed=5, retime=True, compress=False, lead_in=rnd.frames[0],
                            write_truth=False)
    return d / "round.db3", truth.extrinsics.save(d / "camera-to-robot.json"), rnd


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from runtime.collect import collect
    from runtime.learning.train import train_from_dataset

    cfg = load_config(CELL)
    d = tmp_path_factory.mktemp("model")
    collect(cfg, 20.0, d / "data", seed=3, progress=False)
    train_from_dataset(d / "data", cfg, d / "model")
    return d / "model"


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=BROWSER_ARGS)
        yield b
        b.close()


def _session(emulator, rec, cal, tmp_path, worker: str, model=None, **perception):
    cfg = load_config(CELL)
    station = parse_station({
        "robot": {"host": emulator.host, "reconnect_interval_s": 0.2, "connect_timeout_s": 3.0},
        "perception": {"calibration": str(cal), "recording": str(rec), "recording_loop": True,
                       "worker": worker, **perception},
        "buttons": {"keyboard": False},
        "hmi": {"port": 0},
    }, "test-station", cfg)
    kw = {"mode": "execute", "policy": "greedy", "model_dir": model} if model else {}
    s = open_session(cfg, station, backend="real", out=tmp_path / "data", autostart=True,
                     web=True, record_streams=tmp_path / "streams", **kw)
    s.start_web()
    return s


def test_the_cell_in_real_time_wiring(emulator, round_recording, model, browser, tmp_path,
                                      wait_until, thread_nices):
    rec, cal, rnd = round_recording
    # the worker at nice 3 ([perception] nice; raising it needs no privilege)
    s = _session(emulator, rec, cal, tmp_path, "process", model, nice=3)
    ctl = s.controller
    th = threading.Thread(target=s.run, daemon=True)
    try:
        th.start()
        page = browser.new_page()
        page.goto(s.hmi.url)
        wait_until(lambda: ctl.x_h is not None, 60, "a human estimate from the worker")
        # the operator arrives at area 0 and presses its button (UR DI 0), held until the
        # controller has seen it (a late tick on a loaded PC cannot miss it)
        emulator.control.set_human(list(rnd.positions_m[0]))
        emulator.control.set_digital_input(0, True)
        wait_until(lambda: ctl.h_op == 0, 30, "the operator's button")
        emulator.control.set_digital_input(0, False)
        wait_until(lambda: ctl.tasks_done >= 1, 120, "a task done")
        # estimates keep arriving: five more frames processed (a count, not a rate)
        n0 = ctl.snapshot(history=False)["timing"]["frames_processed"]
        wait_until(lambda: ctl.snapshot(history=False)["timing"]["frames_processed"] >= n0 + 5,
                   60, "new estimates")
        states = [st.id for st in CellMachine.states]  # the page shows one of them
        page.wait_for_function(f"{states!r}.includes(document.getElementById('state')"
                               ".textContent)", timeout=30_000)
        assert page.inner_text("#state") in states
        st = ctl.snapshot(history=False)
        assert st["timing"]["frames_processed"] > 0 and st["timing"]["rtde_packages"] > 0
        assert st["timing"]["perception_pid"] is not None  # the tracker's worker process
        # every thread of the worker at its nice value, MediaPipe's too (started after it)
        nices = thread_nices(st["timing"]["perception_pid"])
        assert len(nices) >= 3 and set(nices) == {3}
        assert ctl.timing.perception(ctl)["nice_error"] is None
        # the tick is phase-locked to the camera's frames: it planned reads from the worker's
        # estimates (counts only: whether each estimate was in time is the bench's figure)
        assert st["timing"]["phase_lock"] is True
        wait_until(lambda: ctl.timing.summary(ctl)["phase_lock"]["plans"] >= 5, 60,
                   "planned reads")
        # what the age is made of: each estimate's time in the worker, which holds the pose's
        perf = ctl.timing.summary(ctl)["perception"]
        assert perf["estimate_ms_p50"] >= perf["pose_ms_p50"] > 0
        assert perf["estimate_ms_p99"] >= perf["estimate_ms_p50"]
        # which process uses and waits for CPU: the cell's own processes, by their pids
        # (runtime/controller/cpuwatch.py; figures are the bench's, the names are wiring)
        wait_until(lambda: ((ctl.snapshot(history=False)["timing"]["cpu"] or {})
                            .get("processes", {}).keys() >= {"controller", "perception",
                                                             "rtde_receiver", "rtde_control"}),
                   30, "the CPU watch's figures for the cell's processes")
        cpu = ctl.snapshot(history=False)["timing"]["cpu"]
        assert cpu["processes"]["perception"]["pid"] == st["timing"]["perception_pid"]
        assert cpu["processes"]["controller"]["pid"] == os.getpid()
        assert cpu["processes"]["rtde_receiver"]["pid"] != os.getpid()
        page.wait_for_function("document.getElementById('cpu').textContent"
                               ".includes('perception')", timeout=30_000)
    finally:
        ctl.command("stop", "test")
        th.join(30)
        s.close()
    assert ctl.state == "stopped" and ctl.fault_reason is None
    ds = load_dataset(s.out)
    ev = read_events(s.out)
    # every sample the controller took is on disk, once, in order (whether a loaded PC let a
    # tick slip is timing: bench/realtime_cell.py counts the 10 Hz slots)
    assert len(ds) == ctl.samples > 10
    for run in np.unique(ds.run):
        assert np.all(np.diff(ds.t_s[ds.run == run]) > 0)
    assert np.isfinite(ds.x_h[:, 0]).sum() > 10  # the camera's estimates reached the samples
    assert any(e["kind"] == "decision" and e["policy"] == "greedy" for e in ev)
    assert (tmp_path / "streams" / "session.mcap").stat().st_size > 0
    # the session file holds the CPU watch's samples (/cell/cpu), each once, as the status
    # showed them: the same processes, named
    from mcap.reader import make_reader

    with open(tmp_path / "streams" / "session.mcap", "rb") as f:
        cpu_msgs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(
            topics=["/cell/cpu"])]
    assert cpu_msgs, "no /cell/cpu message in the session file"
    assert len({m["sample"] for m in cpu_msgs}) == len(cpu_msgs)
    assert any({"controller", "perception", "rtde_receiver"} <= m["processes"].keys()
               for m in cpu_msgs)


def test_a_slow_tracker_raises_the_overload_warning(emulator, round_recording, browser,
                                                    tmp_path, wait_until, monkeypatch):
    from drivers.perception import pose
    from runtime.hmi.status import format_status

    real = pose.MediaPipePoseEstimator.estimate

    def slow(self, rgb):
        time.sleep(0.7)  # the PC cannot keep up (on purpose)
        return real(self, rgb)

    monkeypatch.setattr(pose.MediaPipePoseEstimator, "estimate", slow)
    rec, cal, _ = round_recording
    s = _session(emulator, rec, cal, tmp_path, "thread")  # in this process: the patch applies
    ctl = s.controller
    th = threading.Thread(target=s.run, daemon=True)
    try:
        th.start()
        page = browser.new_page()
        page.goto(s.hmi.url)
        wait_until(lambda: "overload_perception" in ctl.warnings, 90, "the overload warning")
        text = ctl.warnings["overload_perception"]
        assert "cannot keep up" in text and "s old when used" in text
        assert "cannot keep up" in format_status(ctl.snapshot(history=False), width=1000)
        page.wait_for_function(
            "document.querySelector('#warnings .warning[data-key=\"overload_perception\"]')"
            " !== null", timeout=10_000)
        # beside the warning: the CPU per process (here the tracker sleeps: it is short of
        # time, not of CPU, and the line says what each process used and waited)
        wait_until(lambda: ctl.snapshot(history=False)["timing"]["cpu"] is not None, 30,
                   "the CPU watch's figures")
        snap = ctl.snapshot(history=False)
        assert "overload_perception" in snap["warnings"]  # the tracker stays slow
        line = format_status(snap, width=1000)
        assert "CPU: " + snap["timing"]["cpu"]["text"] in line
        page.wait_for_function("document.getElementById('cpu').textContent"
                               ".includes('controller')", timeout=10_000)
    finally:
        ctl.command("stop", "test")
        th.join(30)
        s.close()
    ev = read_events(s.out)
    assert any(e["kind"] == "warning" and e["warning"] == "overload_perception" for e in ev)
