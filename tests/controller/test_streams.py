"""Stream recordings (drivers/streams.py): a session recorded on the simulated cell replays
through the same controller, call for call, and a replay that decides otherwise stops there."""

from __future__ import annotations

import json

import pytest

from drivers.streams import FILE, StreamDivergence, StreamEnd, StreamError, StreamReplay
from runtime.backends import BackendError
from runtime.config import load_scenario
from runtime.controller.session import open_session

TASKS = 6


def _run(tmp_path, name, seed=3, tasks=TASKS, **kw):
    cfg = load_scenario("paper-real")
    s = open_session(cfg, out=tmp_path / name, max_tasks=tasks, seed=seed, web=False,
                     keyboard=False, autostart=True, **kw)
    try:
        res = s.run()
    finally:
        s.close()
    return s, res


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("streams")
    s, res = _run(tmp, "live", record_streams=tmp / "rec")
    return tmp, s, res


def test_a_recorded_session_replays_to_the_same_dataset(recorded, tmp_path):
    tmp, live, res = recorded
    assert live.controller.tasks_done == TASKS and res.final_state == "stopped"
    rp = StreamReplay(tmp / "rec")
    assert rp.meta["backend"] == "sim" and rp.meta["scenario"] == "paper-real"
    assert not rp.partial_tail and len(rp.records) > 4 * res.ticks  # 4-5 calls per tick
    kinds = {(r["d"], r["m"]) for r in rp.records}
    assert {("clock", "now_s"), ("robot", "read_latest"), ("robot", "move_l"),
            ("robot", "motion_status"), ("tracker", "read_latest"),
            ("buttons", "poll")} <= kinds
    again, res2 = _run(tmp_path, "replayed", backend="replay", streams=tmp / "rec")
    assert again.controller.tasks_done == TASKS and res2.ticks == res.ticks
    assert again.backend.streams.remaining == 0  # every recorded call was asked for
    live_csv = (tmp / "live" / "samples.csv").read_text()
    assert live_csv.count("\n") > 100
    assert (tmp_path / "replayed" / "samples.csv").read_text() == live_csv
    ev = [json.loads(v) for v in (tmp / "live" / "events.jsonl").read_text().splitlines()]
    ev2 = [json.loads(v) for v in
           (tmp_path / "replayed" / "events.jsonl").read_text().splitlines()]
    assert [e["kind"] for e in ev2] == [e["kind"] for e in ev]
    def picks(events):  # the policy's wall time is the one thing a replay does not repeat
        return [{k: v for k, v in e.items() if k != "policy_wall_s"} for e in events
                if e["kind"] == "decision"]

    assert len(picks(ev)) == TASKS and picks(ev2) == picks(ev)


def test_a_replay_with_another_policy_stops_where_it_first_decides_otherwise(recorded,
                                                                             tmp_path):
    tmp, _, _ = recorded
    with pytest.raises(StreamDivergence, match=r"streams.jsonl: line \d+: the policy chose "
                                               r"box \d where the recording has box \d"):
        _run(tmp_path, "rr", backend="replay", streams=tmp / "rec", mode="execute",
             policy="round-robin")
    # what the replay recorded until then is on disk, and matches the live run so far
    replayed = (tmp_path / "rr" / "samples.csv").read_text()
    assert replayed.count("\n") > 1
    assert (tmp / "live" / "samples.csv").read_text().startswith(replayed)


def _exhaust(rp: StreamReplay) -> None:
    rp.pos = len(rp.records)
    rp.call("clock", "now_s")


def test_a_cut_recording_replays_what_it_holds_and_a_corrupt_one_names_the_line(recorded,
                                                                                tmp_path):
    tmp, _, _ = recorded
    lines = (tmp / "rec" / FILE).read_bytes().split(b"\n")
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / FILE).write_bytes(b"\n".join(lines[:400]) + b"\n" + lines[400][:17])
    rp = StreamReplay(cut)
    assert rp.partial_tail and len(rp.records) == 399
    short, res = _run(tmp_path, "short", backend="replay", streams=cut)
    assert not short.controller.finished and short.controller.fault_reason is None
    ended = (tmp_path / "short" / "events.jsonl").read_text().splitlines()[-1]
    assert '"kind": "input_ended"' in ended and "end of the recording (399 calls)" in ended
    assert (tmp_path / "short" / "samples.csv").read_text().count("\n") > 5  # kept on disk
    with pytest.raises(StreamEnd):  # asked past the end
        _exhaust(StreamReplay(cut))
    bad = tmp_path / "bad"
    bad.mkdir()
    rec = json.loads(lines[50])
    broken = [*lines[:50], b"{not json", *lines[51:]]
    (bad / FILE).write_bytes(b"\n".join(broken))
    with pytest.raises(StreamError, match=r"bad/streams.jsonl: line 51: \(line\): not JSON"):
        StreamReplay(bad)
    old = json.loads(lines[0])
    old["version"] = 1
    (bad / FILE).write_bytes(b"\n".join([json.dumps(old).encode(), *lines[1:]]))
    with pytest.raises(StreamError, match=r"line 1: version: version 1, recorded before "
                                           r"scheduling decisions were.*record the session again"):
        StreamReplay(bad)
    dec = next(i for i, v in enumerate(lines) if b'"m":"decision","a":[],"r":{' in v)
    broken = json.loads(lines[dec])
    broken["r"]["action"] = "box2"
    (bad / FILE).write_bytes(b"\n".join([*lines[:dec], json.dumps(broken).encode(),
                                          *lines[dec + 1:]]))
    with pytest.raises(StreamError, match=rf"line {dec + 1}: r: malformed controller.decision"):
        StreamReplay(bad)
    rec["m"] = "teleport"
    (bad / FILE).write_bytes(b"\n".join([*lines[:50], json.dumps(rec).encode(), *lines[51:]]))
    with pytest.raises(StreamError, match=r"line 51: d/m: unknown call \w+\.teleport"):
        StreamReplay(bad)
    with pytest.raises(StreamError, match=r"line 1: meta.scenario: recorded on 'paper-real', "
                                           r"replayed on 'paper-sim'"):
        open_session(load_scenario("paper-sim"), backend="replay", streams=tmp / "rec",
                     out=tmp_path / "x", web=False, keyboard=False)
    with pytest.raises(StreamError, match=r"streams.jsonl: line 0: \(file\): missing"):
        open_session(load_scenario("paper-real"), backend="replay", streams=tmp_path,
                     out=tmp_path / "y", web=False, keyboard=False)
    with pytest.raises(BackendError, match="needs a stream recording"):
        open_session(load_scenario("paper-real"), backend="replay", out=tmp_path / "z",
                     web=False, keyboard=False)
    with pytest.raises(FileExistsError):  # a recording is never overwritten
        _run(tmp_path, "again", record_streams=tmp / "rec")


def test_the_command_line_records_and_replays(tmp_path):
    import subprocess
    import sys

    def run(*args):
        return subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--config",
                               "paper-real", "--tasks", "3", "--seed", "5", "--no-status",
                               "--no-web", *args], capture_output=True, text=True,
                              timeout=120, cwd=tmp_path)

    live = run("--out", "live", "--record-streams", "rec")
    assert live.returncode == 0, live.stderr
    assert json.loads(live.stdout.splitlines()[-1])["streams"] == "rec/streams.jsonl"
    rep = run("--backend", "replay", "--streams", "rec", "--out", "rep")
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout.splitlines()[-1])["tasks"] == 3
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "live" / "samples.csv").read_text()
    other = run("--backend", "replay", "--streams", "rec", "--out", "rr", "--mode", "execute",
                "--policy", "round-robin")
    assert other.returncode == 1 and "replay diverged: rec/streams.jsonl: line" in other.stderr
    assert "Traceback" not in other.stderr
    info = subprocess.run([sys.executable, "-m", "runtime.cli", "streams", "rec"],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    summary = json.loads(info.stdout)
    assert info.returncode == 0 and summary["calls_by_kind"]["robot.move_l"] > 0
    assert summary["duration_s"] > 30 and summary["meta"]["session"]["seed"] == 5
    wrong = run("--streams", "rec", "--out", "x")
    assert wrong.returncode == 2 and "--streams is for --backend replay" in wrong.stderr


def test_operator_commands_are_replayed_at_the_tick_they_were_taken(tmp_path):
    cfg = load_scenario("paper-real")
    live = open_session(cfg, out=tmp_path / "live", max_tasks=3, seed=4, web=False,
                        keyboard=False, autostart=True, record_streams=tmp_path / "rec")
    ctl = live.controller

    def operator() -> None:  # the web page's pause and resume, from outside the tick
        if ctl.ticks == 150:
            ctl.command("pause", "web")
        if ctl.ticks == 230:
            ctl.command("resume", "web")

    try:
        live.run(on_tick=operator)
    finally:
        live.close()
    events = (tmp_path / "live" / "events.jsonl").read_text()
    assert '"to": "paused"' in events and '"event": "resume"' in events
    taken = StreamReplay(tmp_path / "rec").summary()["commands"]
    assert [c["commands"] for c in taken] == [["pause"], ["resume"]]
    assert taken[0]["line"] < taken[1]["line"]
    rep = open_session(cfg, backend="replay", streams=tmp_path / "rec", out=tmp_path / "rep",
                       max_tasks=3, seed=4, web=False, keyboard=False, autostart=True)
    try:
        rep.run()  # no operator this time: the commands come from the recording
    finally:
        rep.close()
    assert rep.backend.streams.remaining == 0
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "live" / "samples.csv").read_text()
    assert '"to": "paused"' in (tmp_path / "rep" / "events.jsonl").read_text()


def test_faults_replay_too_a_lost_link_its_failed_reconnects_and_a_lost_human(tmp_path):
    cfg = load_scenario("paper-real")
    live = open_session(cfg, out=tmp_path / "live", max_tasks=3, seed=6, web=False,
                        keyboard=False, autostart=True, record_streams=tmp_path / "rec")
    ctl, cell = live.controller, live.backend.sim

    def faults() -> None:
        if ctl.ticks == 120:
            cell.drop_connection(down_s=3.0)  # connect() raises DeviceError for 3 s
        if ctl.ticks == 300:
            cell.hide_human()
        if ctl.ticks == 340:
            cell.hide_human(False)

    try:
        live.run(on_tick=faults)
    finally:
        live.close()
    rp = StreamReplay(tmp_path / "rec")
    errors = [r for r in rp.records if "e" in r]
    assert errors and {(r["d"], r["m"], r["e"][0]) for r in errors} == {
        ("robot", "connect", "DeviceError")}
    assert any(r["d"] == "tracker" and r["r"].status.value == "no_person" for r in rp.records)
    rep = open_session(cfg, backend="replay", streams=tmp_path / "rec", out=tmp_path / "rep",
                       max_tasks=3, seed=6, web=False, keyboard=False, autostart=True)
    try:
        rep.run()
    finally:
        rep.close()
    assert rep.controller.tasks_done == 3 and rep.backend.streams.remaining == 0
    def attempts(name):  # the reconnects, failures with the error's class and text included
        return [e for e in (json.loads(v) for v in
                            (tmp_path / name / "events.jsonl").read_text().splitlines())
                if e["kind"] in ("reconnect_attempt", "connection_restored")]

    assert attempts("rep") == attempts("live")
    summary = rp.summary()
    assert summary["errors"] and {e["call"] for e in summary["errors"]} == {"robot.connect"}
    assert summary["errors"][0]["error"] == "DeviceError"
    assert summary["calls_by_kind"]["robot.connect"] > len(summary["errors"])  # then one worked
    assert attempts("live")[0]["result"].startswith("failed: DeviceError")
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "live" / "samples.csv").read_text()


def test_a_killed_recording_keeps_every_call_written_and_replays_up_to_there(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    p = subprocess.Popen([sys.executable, "-m", "runtime.cli", "run", "--config", "paper-real",
                          "--tasks", "40", "--seed", "8", "--pace", "20", "--no-status",
                          "--no-web", "--out", "live", "--record-streams", "rec"],
                         cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        f = tmp_path / "rec" / FILE
        while time.monotonic() < deadline and (not f.exists() or f.stat().st_size < 200_000):
            time.sleep(0.05)
        p.send_signal(signal.SIGKILL)  # no clean-up of any kind
    finally:
        p.wait(timeout=30)
    rp = StreamReplay(tmp_path / "rec")
    assert len(rp.records) > 1000 and rp.meta["backend"] == "sim"
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--config", "paper-real",
                        "--no-status", "--backend", "replay", "--streams", "rec", "--out", "rep"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    # the recorded run's seed, policy and task count are the replay's defaults
    assert r.returncode == 0 and "replay: the recording ends here" in r.stderr, r.stderr
    assert "(replay, collect, policy random)" in r.stderr
    live = (tmp_path / "live" / "samples.csv").read_text().splitlines()
    rep = (tmp_path / "rep" / "samples.csv").read_text().splitlines()
    # the replay wrote every sample the live run had written when it was killed (it may have
    # got one tick further than the last flushed sample row)
    assert len(rep) >= len(live) - 1 > 100 and rep[:len(live) - 1] == live[:-1]


def test_a_recorded_error_replays_with_its_class_name_and_base(tmp_path):
    from drivers.base import DeviceError, DeviceNotConnectedError
    from drivers.streams import RecordedError, StreamWriter

    class URProgramNotRunningError(DeviceError):
        pass

    w = StreamWriter(tmp_path, {"scenario": "x"})
    for exc in (URProgramNotRunningError("script not running"),
                DeviceNotConnectedError("not connected"), KeyError("q")):
        def boom(exc=exc):
            raise exc
        with pytest.raises(type(exc)):
            w.call("robot", "recover", boom)
    w.close()
    rp = StreamReplay(tmp_path)
    with pytest.raises(DeviceError, match="script not running") as e:
        rp.call("robot", "recover")
    assert type(e.value).__name__ == "URProgramNotRunningError"
    with pytest.raises(DeviceNotConnectedError):
        rp.call("robot", "recover")
    with pytest.raises(RecordedError, match="KeyError: 'q'"):
        rp.call("robot", "recover")


def test_a_policy_switched_during_the_session_is_switched_in_the_replay_too(tmp_path):
    cfg = load_scenario("paper-real")
    live = open_session(cfg, out=tmp_path / "live", max_tasks=8, seed=9, web=False,
                        keyboard=False, autostart=True, record_streams=tmp_path / "rec")
    ctl, asked = live.controller, []

    def integrator() -> None:  # the web page's policy form, from outside the tick
        for at, name in ((3, "round-robin"), (6, "reactive")):
            if ctl.tasks_done == at and name not in asked:
                live.switch_policy(name)
                asked.append(name)

    try:
        live.run(on_tick=integrator)
    finally:
        live.close()

    def switches(name):
        return [(e["policy"], e["mode"]) for e in (json.loads(v) for v in (
            tmp_path / name / "events.jsonl").read_text().splitlines())
            if e["kind"] == "policy_switched"]

    assert switches("live") == [("round-robin", "execute"), ("reactive", "execute")]
    summary = StreamReplay(tmp_path / "rec").summary()
    assert [(w["policy"], w["model"], w["mode"]) for w in summary["policy_switches"]] == [
        ("round-robin", None, "execute"), ("reactive", None, "execute")]
    assert summary["meta"]["session"] == {"mode": "collect", "policy": "random", "model": None,
                                          "seed": 9, "max_tasks": 8, "variant": 1}
    # the decisions taken, with their lines: round-robin's first two (boxes 0, 1) at tasks 5, 6
    boxes = [d["box"] for d in summary["decisions"]]
    assert len(boxes) == 8 and boxes[4:6] == [0, 1]
    lines = [d["line"] for d in summary["decisions"]]
    assert lines == sorted(set(lines))
    rep, _ = _run(tmp_path, "rep", seed=9, tasks=8, backend="replay", streams=tmp_path / "rec")
    assert rep.backend.streams.remaining == 0 and rep.controller.policy.name == "reactive"
    assert switches("rep") == switches("live")
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "live" / "samples.csv").read_text()


def test_a_background_job_replays_where_its_call_was_recorded(tmp_path):
    """A recovery on its own thread: live, its robot.recover fell between two clock reads and
    the tick took its result two ticks later; the replay runs the job at that place and gives
    the result at that tick, however the threads would have interleaved."""
    from drivers.streams import StreamWriter

    w = StreamWriter(tmp_path, {"scenario": "x"})
    result = {}

    def take():
        return result.pop("r", None)

    assert w.taken("recovery", take) is None  # nothing yet: nothing recorded
    w.call("clock", "now_s", lambda: 1.0)
    w.call("robot", "recover", lambda: None, (True,))  # the job's thread
    result["r"] = "ok"
    w.call("clock", "now_s", lambda: 1.1)
    assert w.taken("recovery", take) == "ok"
    w.call("clock", "now_s", lambda: 1.2)

    def boom():
        raise KeyError("q")

    with pytest.raises(KeyError):  # what the tick took raised: recorded as such
        w.taken("decision", boom)
    w.close()
    rp = StreamReplay(tmp_path)
    ran, mine = [], {}

    def job():
        rp.call("robot", "recover", (True,))
        ran.append(rp.pos)
        mine["r"] = "ok"

    rp.start_job("recovery", job)
    assert rp.job_alive("recovery") and rp.taken("recovery", lambda: mine.pop("r")) is None
    assert rp.call("clock", "now_s") == 1.0 and not ran  # not yet: the clock read came first
    assert rp.call("clock", "now_s") == 1.1 and ran == [2]  # run at its place, then the read
    assert not rp.job_alive("recovery")
    assert rp.taken("recovery", lambda: mine.pop("r")) == "ok" and not mine
    assert rp.call("clock", "now_s") == 1.2
    from drivers.streams import RecordedError

    with pytest.raises(RecordedError, match="KeyError: 'q'"):
        rp.decision(None)
    assert rp.remaining == 0
