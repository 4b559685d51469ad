"""The recorder's bound on a power cut: the station's ``[recording] at_risk_s``, validated like
the other keys, reaches the data set's writer and the session's; each fsyncs on its schedule
off the caller's thread; files replaced whole are whole whenever they are read."""

from __future__ import annotations

import json
import threading
from dataclasses import replace

import pytest

from drivers.durable import Syncer, replace_file
from runtime.config import ConfigError
from runtime.controller.settings import RecordingSettings, StationConfig, load_station


def test_the_station_key_is_validated_like_the_others(tmp_path):
    p = tmp_path / "station.toml"
    assert load_station(None).recording == RecordingSettings(at_risk_s=1.0)
    assert RecordingSettings().sync_s == 0.5
    p.write_text("[recording]\nat_risk_s = 0.4\n")
    st = load_station(p)
    assert st.recording.at_risk_s == 0.4 and st.recording.sync_s == 0.2
    for text, words in (("at_risk_s = 0", "recording.at_risk_s: expected a number >= 0.02"),
                        ("at_risk_s = 120", "recording.at_risk_s: expected a number <= 60"),
                        ('at_risk_s = "1"', "recording.at_risk_s: expected a number"),
                        ("fsync = true", "recording.fsync")):
        p.write_text(f"[recording]\n{text}\n")
        with pytest.raises(ConfigError) as ei:
            load_station(p)
        assert str(p) in str(ei.value) and words in str(ei.value), ei.value


def test_a_session_reaches_both_writers_with_the_stations_schedule(tmp_path):
    from runtime.config import load_scenario
    from runtime.controller.session import open_session

    station = replace(StationConfig(), recording=RecordingSettings(at_risk_s=0.3))
    s = open_session(load_scenario("paper-real-calm"), station, out=tmp_path / "data",
                     record_streams=tmp_path / "session", web=False, keyboard=False,
                     autostart=True, max_tasks=2)
    try:
        assert s.recorder.syncer.interval_s == pytest.approx(0.15)
        sink = s.backend.streams.sink
        assert sink.sync_s == pytest.approx(0.15) and sink.flush_s == pytest.approx(0.15)
        s.run(pace=0.0)
    finally:
        s.close()
    assert s.recorder.syncer.syncs >= 1 and s.recorder.syncer.error is None
    assert sink.fsync_s and sink.max_at_risk_s > 0


def test_the_session_writer_closes_and_fsyncs_a_chunk_on_its_schedule(tmp_path, wait_until):
    from drivers.streams import StreamWriter
    from drivers.streams.mcapfile import read_session

    w = StreamWriter(tmp_path, {"scenario": "x"}, views=False, sync_s=0.05)
    try:
        for i in range(20):
            w.call("clock", "now_s", lambda i=i: i * 0.1)
        w._push()
        # a chunk far below chunk_bytes is on disk (fsynced) while the writer still runs
        wait_until(lambda: len(w.sink.fsync_s) >= 1, 30, "the first fsync")
        got = read_session(tmp_path)
        assert len([m for m in got.messages if m.topic == "/calls/clock.now_s"]) == 20
        assert not got.complete  # no footer yet: the recording goes on
    finally:
        w.close()
    assert read_session(tmp_path).complete


def test_the_syncer_syncs_what_was_written_and_counts_its_exposure(tmp_path, wait_until):
    f = open(tmp_path / "rows", "a")  # noqa: SIM115
    sy = Syncer(0.02)
    sy.add(f)
    try:
        f.write("x\n")
        f.flush()
        sy.wrote()
        wait_until(lambda: sy.syncs >= 1, 30, "a sync")
        n = sy.syncs
        assert sy._dirty_since is None and sy.max_at_risk_s > 0
        sy.sync()  # nothing written since: no fsync
        assert sy.syncs == n
    finally:
        sy.close()
        f.close()
    with pytest.raises(ValueError, match="interval_s"):
        Syncer(0)


def test_a_file_replaced_whole_is_the_old_or_the_new_for_a_reader_meanwhile(tmp_path):
    p = tmp_path / "meta.json"
    replace_file(p, json.dumps({"n": 0, "pad": "x" * 20000}))
    seen, stop = set(), threading.Event()

    def reader() -> None:
        while not stop.is_set():
            seen.add(json.loads(p.read_text())["n"])  # never a part of a file

    t = threading.Thread(target=reader)
    t.start()
    try:
        for n in range(1, 60):
            replace_file(p, json.dumps({"n": n, "pad": "x" * 20000}))
    finally:
        stop.set()
        t.join(30)
    assert json.loads(p.read_text())["n"] == 59 and seen <= set(range(60))
    assert [q.name for q in tmp_path.iterdir()] == ["meta.json"]  # no temporary left
    assert oct(p.stat().st_mode & 0o777) == oct(0o644 & ~_umask())


def _umask() -> int:
    import os

    m = os.umask(0)
    os.umask(m)
    return m


def test_a_cut_calibration_session_line_is_set_aside_on_resume(tmp_path):
    from calibration.board import BoardSpec
    from calibration.session import MANIFEST, Session, load_session
    from drivers.perception.extrinsics import CameraIntrinsics

    d = tmp_path / "calib"
    s = Session.create(d, "eye-to-hand", BoardSpec(), "", CameraIntrinsics(640, 480, 600.0,
                                                                            600.0, 320.0, 240.0))
    s.add_pose(1, [0.5, 0.0, 0.3, 3.14, 0.0, 0.0], "calib", 1.0)
    s.close()
    with open(d / MANIFEST, "a") as f:
        f.write('{"type": "pose", "id": 2, "ro')  # killed mid-record
    s, _ = Session.resume(d)
    s.add_pose(3, [0.5, 0.1, 0.3, 3.14, 0.0, 0.0], "calib", 2.0)
    s.close()
    data = load_session(d)  # every line whole: the cut one set aside, not glued onto
    assert (d / "manifest.partial").read_text() == '{"type": "pose", "id": 2, "ro\n'
    assert data.max_id == 3 and not data.warnings
