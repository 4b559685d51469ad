"""Sessions (drivers/streams/): a session recorded on the simulated cell into its MCAP file
replays through the same controller, call for call, and a replay that decides otherwise stops
there."""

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
    with pytest.raises(StreamDivergence, match=r"session.mcap: call \d+: the policy chose "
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


def test_a_cut_session_file_replays_its_complete_chunks(tmp_path, monkeypatch):
    import drivers.streams.writer as writer

    monkeypatch.setattr(writer, "CHUNK_BYTES", 40_000)  # a few dozen chunks
    _run(tmp_path, "live", record_streams=tmp_path / "rec")
    whole = StreamReplay(tmp_path / "rec")
    assert whole.complete and whole.partial_tail is None
    raw = (tmp_path / "rec" / FILE).read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / FILE).write_bytes(raw[:len(raw) // 2])  # in the middle of a chunk, no summary
    rp = StreamReplay(cut)
    assert not rp.complete and "set aside" in rp.partial_tail
    n = len(rp.records)
    assert 100 < n < len(whole.records)
    assert [repr(r["r"]) for r in rp.records] == [repr(r["r"]) for r in whole.records[:n]]
    short, res = _run(tmp_path, "short", backend="replay", streams=cut)
    assert not short.controller.finished and short.controller.fault_reason is None
    ended = (tmp_path / "short" / "events.jsonl").read_text().splitlines()[-1]
    assert '"kind": "input_ended"' in ended and f"end of the recording ({n} calls)" in ended
    rep = (tmp_path / "short" / "samples.csv").read_text()
    assert rep.count("\n") > 5 and (tmp_path / "live" / "samples.csv").read_text().startswith(rep)
    with pytest.raises(StreamEnd):  # asked past the end
        _exhaust(StreamReplay(cut))
    (cut / FILE).write_bytes(raw[:20])  # not even the manifest
    with pytest.raises(StreamError, match=r"cut/session.mcap: \(header\): not an MCAP session"):
        StreamReplay(cut)


def _session_with(tmp_path, name, records):
    """A session file whose calls are ``records`` ((device, method, message) each), written
    through the real writer, bad messages included."""
    from drivers.streams import StreamWriter

    w = StreamWriter(tmp_path / name, {"scenario": "paper-real"}, views=False)
    for n, (d, m, msg) in enumerate(records, start=1):
        topic = f"/calls/{d}.{m}"
        if topic not in w.sink.specs:
            w.sink.specs[topic] = next(iter(w.sink.specs.values()))
        w.sink.put(topic, msg, float(n), n)
    w.close()
    return tmp_path / name


def test_a_damaged_or_foreign_session_names_the_file_the_call_and_the_field(recorded, tmp_path):
    tmp, _, _ = recorded
    good = ("clock", "now_s", {"a": [], "r": 1.0})
    with pytest.raises(StreamError, match=r"bad/session.mcap: call 2: \(message\): not JSON"):
        StreamReplay(_session_with(tmp_path, "bad", [good, ("clock", "now_s", b"{not json")]))
    with pytest.raises(StreamError, match=r"call 2: r: malformed controller.decision"):
        StreamReplay(_session_with(tmp_path, "dec", [good, (
            "controller", "decision", {"a": [], "r": {"action": "box2", "info": {}}})]))
    with pytest.raises(StreamError, match=r"call 2: channel: unknown call /calls/robot.teleport"):
        StreamReplay(_session_with(tmp_path, "tp", [good, ("robot", "teleport", {"a": []})]))
    with pytest.raises(StreamError, match=r"call 2: r: missing: neither a result nor an error"):
        StreamReplay(_session_with(tmp_path, "nr", [good, ("clock", "now_s", {"a": []})]))
    with pytest.raises(StreamError, match=r"manifest.scenario: recorded on 'paper-real', "
                                           r"replayed on 'paper-sim'"):
        open_session(load_scenario("paper-sim"), backend="replay", streams=tmp / "rec",
                     out=tmp_path / "x", web=False, keyboard=False)
    with pytest.raises(StreamError, match=r"session.mcap: \(file\): missing"):
        open_session(load_scenario("paper-real"), backend="replay", streams=tmp_path,
                     out=tmp_path / "y", web=False, keyboard=False)
    with pytest.raises(BackendError, match="needs a session"):
        open_session(load_scenario("paper-real"), backend="replay", out=tmp_path / "z",
                     web=False, keyboard=False)
    with pytest.raises(FileExistsError):  # a recording is never overwritten
        _run(tmp_path, "again", record_streams=tmp / "rec")


def test_a_session_of_an_incompatible_version_is_refused_by_name(tmp_path):
    from mcap.writer import Writer

    (tmp_path / "old").mkdir()
    with open(tmp_path / "old" / FILE, "wb") as f:  # what another format version would write
        w = Writer(f)
        w.start()
        w.add_metadata("hrc-cell.session", {"format": "hrc-cell-session", "version": "2",
                                             "manifest": "{}"})
        w.finish()
    with pytest.raises(StreamError, match=r"old/session.mcap: metadata.version: version '2', "
                                           r"written by an incompatible hrc-cell; this one reads "
                                           r"version 3"):
        StreamReplay(tmp_path / "old")
    with open(tmp_path / "old" / FILE, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(StreamError, match=r"metadata: no 'hrc-cell.session' record"):
        StreamReplay(tmp_path / "old")


def test_a_json_lines_recording_is_refused_by_name_and_converted(recorded, tmp_path):
    """A version-2 ``streams.jsonl`` (the format before MCAP), written here from a session's
    calls as the old writer wrote it, is refused by name; converted, it replays to the same
    samples."""
    from drivers.streams.legacy import convert

    tmp, _, _ = recorded
    rp = StreamReplay(tmp / "rec")
    from drivers.streams import read_session

    msgs = sorted((m for m in read_session(tmp / "rec").messages
                   if m.topic.startswith("/calls/")), key=lambda m: m.sequence)
    meta = {k: v for k, v in rp.meta.items() if k in (
        "scenario", "backend", "realtime", "box_replacement", "initial_op", "robot",
        "robot_extras", "robot_reconnects_itself", "session")}
    lines = [json.dumps({"format": "hrc-cell-streams", "version": 2, "meta": meta})]
    for m in msgs:
        d, _, meth = m.topic[len("/calls/"):].partition(".")
        lines.append(json.dumps({"d": d, "m": meth, **json.loads(m.data)}))
    old = tmp_path / "old"
    old.mkdir()
    (old / "streams.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(StreamError, match=r"old/streams.jsonl: format: a JSON-lines stream "
                                           r"recording \(version 2.*hrc-cell streams .*--convert"):
        StreamReplay(old)
    path, n = convert(old)
    assert path == old / FILE and n == len(msgs)
    conv = StreamReplay(old)
    assert conv.meta["converted_from"].endswith("streams.jsonl")
    assert [(r["d"], r["m"], r["a"]) for r in conv.records] == \
        [(r["d"], r["m"], r["a"]) for r in rp.records]
    again, _ = _run(tmp_path, "conv", backend="replay", streams=old)
    assert again.backend.streams.remaining == 0
    assert (tmp_path / "conv" / "samples.csv").read_text() == \
        (tmp / "live" / "samples.csv").read_text()
    v1 = tmp_path / "v1"
    v1.mkdir()
    (v1 / "streams.jsonl").write_text(json.dumps({"format": "hrc-cell-streams", "version": 1,
                                                  "meta": {}}) + "\n")
    with pytest.raises(StreamError, match=r"version 1, recorded before scheduling decisions "
                                           r"were: it cannot be converted"):
        convert(v1)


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
    assert json.loads(live.stdout.splitlines()[-1])["streams"] == "rec/session.mcap"
    rep = run("--backend", "replay", "--streams", "rec", "--out", "rep")
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout.splitlines()[-1])["tasks"] == 3
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "live" / "samples.csv").read_text()
    other = run("--backend", "replay", "--streams", "rec", "--out", "rr", "--mode", "execute",
                "--policy", "round-robin")
    assert other.returncode == 1 and "replay diverged: rec/session.mcap: call" in other.stderr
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
    assert taken[0]["seq"] < taken[1]["seq"]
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
        # a chunk of ~1 MB of messages, ~60 s of cell time, is written every ~3 s at pace 20:
        # wait for three
        while time.monotonic() < deadline and (not f.exists() or f.stat().st_size < 150_000):
            time.sleep(0.05)
        p.send_signal(signal.SIGKILL)  # no clean-up of any kind
    finally:
        p.wait(timeout=30)
    rp = StreamReplay(tmp_path / "rec")
    assert len(rp.records) > 1000 and rp.meta["backend"] == "sim" and not rp.complete
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--config", "paper-real",
                        "--no-status", "--backend", "replay", "--streams", "rec", "--out", "rep"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    # the recorded run's seed, policy and task count are the replay's defaults
    assert r.returncode == 0 and "replay: the recording ends here" in r.stderr, r.stderr
    assert "(replay, collect, policy random)" in r.stderr
    live = (tmp_path / "live" / "samples.csv").read_text().splitlines()
    rep = (tmp_path / "rep" / "samples.csv").read_text().splitlines()
    # the replay wrote the samples of every complete chunk: what the live run wrote up to
    # there (the chunk being filled when it was killed is lost, at most ~60 s of cell time)
    assert len(rep) > 100 and rep == live[:len(rep)]
    assert len(live) - len(rep) <= 60 * 10 + 2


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
    lines = [d["seq"] for d in summary["decisions"]]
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
