"""The ``real`` backend's wiring, end to end without hardware: the UR driver (real ur_rtde)
against the UR controller emulator, the camera human tracker (MediaPipe) replaying a synthetic
RealSense recording through its camera-to-robot calibration file, and an operator button on
a UR digital input read through the driver."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from runtime.config import ConfigError, load_config
from runtime.controller.session import open_session
from runtime.controller.settings import parse_station
from runtime.dataset import load_dataset, read_events

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

CELL = Path(__file__).with_name("fast-cell.toml")
PERSON_M = (0.1, 0.65, 0.25)  # where the recorded operator stands, robot base frame


@pytest.fixture
def recording(tmp_path):
    from sim_backends.synthetic_camera import (
        FrameSpec,
        Person,
        SyntheticCameraSpec,
        write_recording,
    )

    frames = [FrameSpec(people=(Person(PERSON_M),)) for _ in range(90)]
    truth = write_recording(tmp_path / "operator.db3", frames,
                            SyntheticCameraSpec(width=320, height=240), seed=2, pace=True)
    cal = truth.extrinsics.save(tmp_path / "camera-to-robot.json")
    return tmp_path / "operator.db3", cal


def test_real_backend_needs_its_calibration_and_robot_address():
    from runtime.backends import make_backend

    cfg = load_config(CELL)
    with pytest.raises(ConfigError, match=r"st: perception\.calibration: .*calibration file"):
        make_backend("real", cfg, parse_station({}, "st", cfg))
    with pytest.raises(ConfigError, match=r"st: robot\.host: .*address"):
        make_backend("real", cfg, parse_station({"perception": {"calibration": "c.json"}},
                                                "st", cfg))
    for bad, why in ((20, "an integer <= 19"), (-21, "an integer >= -20"), (1.5, "an integer")):
        with pytest.raises(ConfigError, match=rf"st: perception\.nice: expected {why}"):
            parse_station({"perception": {"nice": bad}}, "st", cfg)
    with pytest.raises(ConfigError, match=r"st: perception\.nice: .*worker process"):
        parse_station({"perception": {"nice": 5, "worker": "thread"}}, "st", cfg)


def test_real_backend_runs_tasks_with_the_camera_and_a_di_button(emulator, recording, tmp_path,
                                                                wait_until):
    rec, cal = recording
    cfg = load_config(CELL)
    station = parse_station({
        # tolerant of a loaded machine: stale after 1 s, lost after 3 s without data
        "robot": {"host": emulator.host, "reconnect_interval_s": 0.2, "connect_timeout_s": 10.0,
                  "stale_after_s": 1.0, "lost_after_s": 3.0},
        "controller": {"robot_stale_s": 1.5},
        "perception": {"calibration": str(cal), "recording": str(rec)},
        "buttons": {"keyboard": False},
        "hmi": {"web": False},
    }, "test-station", cfg)
    s = open_session(cfg, station, backend="real", out=tmp_path / "data", max_tasks=3,
                     autostart=True)
    ctl = s.controller
    try:
        assert s.backend.name == "real" and s.backend.realtime
        th = threading.Thread(target=s.run, daemon=True)
        th.start()
        wait_until(lambda: ctl.x_h is not None, 30, "an estimate from the camera tracker")
        # the operator's button on DI 1, held until the controller has seen it (a press
        # shorter than the controller's tick on a loaded machine would be missed: a fixed
        # 0.3 s press is not the point here), then released: still one press
        emulator.control.set_digital_input(1, True)
        wait_until(lambda: ctl.h_op == 1, 30, "the DI button press")
        emulator.control.set_digital_input(1, False)
        th.join(120)
        assert ctl.state == "stopped" and ctl.tasks_done == 3 and ctl.fault_reason is None
    finally:
        s.close()
    ev = read_events(s.out)
    presses = [e for e in ev if e["kind"] == "button" and e["source"] == "ur_di"]
    assert [p["op"] for p in presses] == [1]  # one press, not one per tick it was held
    ds = load_dataset(s.out)
    seen = ds.x_h[~np.isnan(ds.x_h[:, 0])]
    assert len(seen) > 5
    # the camera's estimate, through the calibration file, is where the operator stood
    assert np.linalg.norm(np.median(seen, axis=0) - np.array(PERSON_M)) < 0.15
    # the recording ends: the tracker goes stale, the controller warns and falls back
    warn = [e for e in ev if e["kind"] == "warning" and e["warning"] == "human"]
    assert warn and "fallback" in warn[-1]["text"]
