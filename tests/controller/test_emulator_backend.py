"""The ``emulator`` backend starts the UR controller emulator itself (and stops it after the
run) unless the station names a running one; a named one that does not answer is an error
that says how to start it. End to end: `hrc-cell run --backend emulator` as the only command."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.config import load_config, load_scenario
from runtime.controller.session import open_session
from runtime.controller.settings import parse_station
from runtime.dataset import load_dataset, read_events
from runtime.emulator_link import emulator_command

pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parents[2]
CELL = Path(__file__).with_name("fast-cell.toml")


def _hrc_cell() -> list[str]:
    exe = Path(sys.executable).parent / "hrc-cell"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "runtime.cli"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purpose: it no longer listens
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.slow  # three paper-real tasks in real time: ~55 s
def test_run_on_the_emulator_backend_is_one_command(tmp_path):
    """On a fresh checkout, with no emulator running: the run starts one, does the three
    tasks through the real ur_rtde client, records them, and stops the emulator."""
    out = tmp_path / "data"
    cmd = _hrc_cell() + ["run", "--config", "paper-real", "--backend", "emulator",
                         "--autostart", "--tasks", "3",
                         "--out", str(out), "--port", "0",  # a free port: runs side by side
                         "--summary-json", str(tmp_path / "summary.json")]
    r = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=200,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["state"] == "stopped" and summary["tasks"] == 3 and summary["fault"] is None
    assert summary == json.loads((tmp_path / "summary.json").read_text())
    started = re.search(r"UR controller emulator started on (127\.\d+\.\d+\.\d+) \(pid (\d+)",
                        r.stderr)
    assert started, r.stderr[-3000:]
    host, pid = started.group(1), int(started.group(2))
    assert not _alive(pid)  # stopped with the run
    ds = load_dataset(out)
    assert len(ds) == summary["samples"] > 100
    ev = read_events(out)
    (start,) = [e for e in ev if e["kind"] == "session_start"]
    assert start["backend"] == "emulator" and start["scenario"] == "paper-real"
    assert len([e for e in ev if e["kind"] == "task_end"]) == 3
    assert len([e for e in ev if e["kind"] == "decision"]) == 3
    assert "powered on" not in r.stderr and host in r.stderr


def test_a_named_emulator_that_is_not_running_says_how_to_start_it(tmp_path):
    """The station names an emulator (robot.host): nothing is started, and when nothing
    answers there the message is the emulator's, with the command that starts it for this cell
    and station (no "is it powered on")."""
    from sim_backends.ur_emulator.process import free_loopback_host

    host = free_loopback_host(100 + (os.getpid() + 30) % 120, range(62500, 62600))
    st = tmp_path / "station.toml"
    st.write_text(f'[robot]\nhost = "{host}"\ntcp_offset = [0, 0, 0.1, 0, 0, 0]\n'
                  '[emulator]\ncontrol_port = 30177\n')
    cell = tmp_path / "my-cell.toml"
    cell.write_text(CELL.read_text())
    r = subprocess.run(_hrc_cell() + ["run", "--config", str(cell), "--backend", "emulator",
                                      "--station", str(st), "--tasks", "1", "--no-web",
                                      "--out", str(tmp_path / "data")],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 2, r.stderr
    (line,) = r.stderr.strip().splitlines()  # one line, naming the file and the field
    assert line.startswith(f"hrc-cell run: {st}: robot.host: no UR controller emulator answers "
                           f"at {host} (control channel port 30177: Connection refused)")
    assert (f"`hrc-cell emulator --host {host} --scenario {cell} --control-port 30177 "
            "--tcp-offset=0.0,0.0,0.1,0.0,0.0,0.0`") in line
    assert "leave robot.host out of the station file" in line
    assert "powered on" not in line and "UR controller emulator started" not in r.stderr


def test_the_started_emulator_follows_the_station_and_stops_with_the_session(tmp_path):
    """Without robot.host the session starts the emulator for this cell, with the station's
    TCP offset (the driver checks it against the controller's) and control port; it is gone
    once the session is closed, also when the run did not finish."""
    cfg = load_config(CELL)
    station = parse_station({"robot": {"tcp_offset": [0, 0, 0.1, 0, 0, 0],
                                       "connect_timeout_s": 10.0},
                             "emulator": {"control_port": 30178}}, "test-station", cfg)
    s = open_session(cfg, station, backend="emulator", out=tmp_path / "data", max_tasks=1,
                     web=False, keyboard=False, autostart=True)
    link = s.backend.emulator
    try:
        assert link.started and link.process.alive()
        assert s.backend.robot.host == link.host and s.backend.robot.is_connected
        assert link.process.control.port == 30178  # the station's control port...
        assert link.process.control.status()["host"] == link.host  # ...answers
        assert link.process.ready["scenario"] == cfg.name  # the cell being run
        # the driver connected with its TCP offset: the controller reports the same tool
        assert s.backend.robot.tcp_check_error_m < 1e-9
        s.run()
        assert s.controller.tasks_done == 1 and s.controller.fault_reason is None
    finally:
        s.close()
    assert link.process is None  # stopped: nothing listens there any more
    from sim_backends.ur_emulator.process import EmulatorControl, EmulatorError

    with pytest.raises(EmulatorError):
        EmulatorControl(link.host, 30178, timeout_s=2.0).status()


def test_the_emulator_command_fits_the_cell():
    cfg = load_scenario("paper-real")
    st = parse_station({}, "st.toml", cfg)
    assert emulator_command(cfg, st, "127.0.0.2") == \
        "hrc-cell emulator --host 127.0.0.2 --scenario paper-real"
    own = load_config(CELL)  # a cell file: its path, so the emulator runs the same cell
    assert emulator_command(own, st, "127.0.0.3") == \
        f"hrc-cell emulator --host 127.0.0.3 --scenario {CELL}"
