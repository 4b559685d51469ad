"""The recorded session in tests/data/session-emulator-camera/ (scripts/make_test_session.py:
the real ur_rtde client against the UR emulator, MediaPipe on a synthetic RealSense recording,
real time): a strict replay gives the live run's samples and decisions; a shadow replay with
another model reports on every decision and recomputes x_h on the camera recording; a cut
session file, a missing camera recording and a session of an incompatible version are refused
or handled with a clear message; the `mcap` library opens the file; `hrc-cell streams` reads it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.streams import FILE, StreamError, StreamReplay
from runtime.config import load_config
from runtime.controller.session import open_session
from runtime.dataset import read_events

pytestmark = pytest.mark.timeout(300)

DATA = Path(__file__).resolve().parents[1] / "data" / "session-emulator-camera"
CELL = Path(__file__).with_name("fast-cell.toml")


def _decisions(events):  # the policy's wall time is the one thing a replay does not repeat
    return [{k: v for k, v in e.items() if k != "policy_wall_s"} for e in events
            if e["kind"] == "decision"]


def _replay(streams, out):
    s = open_session(load_config(CELL), backend="replay", streams=streams, out=out,
                     max_tasks=4, seed=5, web=False, keyboard=False, autostart=True)
    try:
        res = s.run()
    finally:
        s.close()
    return s, res


def test_the_recorded_session_replays_to_its_samples_and_decisions(tmp_path):
    rp = StreamReplay(DATA)
    assert rp.complete and rp.partial_tail is None
    assert rp.meta["backend"] == "real" and rp.meta["realtime"] is True
    assert rp.camera == DATA / "camera.db3" and rp.meta["camera"]["file"] == "camera.db3"
    assert rp.meta["versions"]["mcap"] == "1.6.0" and rp.meta["calibration"]["content"]
    assert rp.meta["cell"]["name"] == "fast-cell" and "[robot]" in rp.meta["cell"]["toml"]
    tracked = [r["r"] for r in rp.records if r["d"] == "tracker"]
    assert sum(e.ok for e in tracked) > 50  # MediaPipe found the person in the recording
    s, res = _replay(DATA, tmp_path / "rep")
    assert s.controller.tasks_done == 4 and s.backend.streams.remaining == 0
    live = (DATA / "live" / "samples.csv").read_text()
    assert live.count("\n") > 50 and (tmp_path / "rep" / "samples.csv").read_text() == live
    want = _decisions(read_events(DATA / "live"))
    got = _decisions(read_events(tmp_path / "rep"))
    # the recording predates the decision records' available boxes, probabilities and state
    # (runtime/collect.py): the replay agrees on every field it has, and adds those
    assert len(want) == 4 and [{k: e[k] for k in w} for e, w in zip(got, want, strict=True)] \
        == want
    assert all({"available", "probabilities", "state"} <= set(e) for e in got)


def test_a_shadow_replay_with_another_model_reports_every_decision(tmp_path):
    from dataclasses import replace

    from runtime.collect import collect
    from runtime.experiments.shadow import shadow_replay
    from runtime.learning.train import train_from_dataset

    cfg = load_config(CELL)
    collect(cfg, 15.0, tmp_path / "data", seed=1, progress=False)
    small = replace(cfg, learning=replace(cfg.learning, max_epochs=10, hidden_layers=2,
                                          patience=4))
    train_from_dataset(tmp_path / "data", small, tmp_path / "m", seed=0)
    rep = shadow_replay(DATA, "greedy", tmp_path / "m", out=tmp_path / "shadow")
    assert [f.name for f in sorted((tmp_path / "shadow").glob("shadow.*"))] == [
        "shadow.json", "shadow.md", "shadow.png"]
    live = _decisions(read_events(DATA / "live"))
    assert len(rep.decisions) == len(live) == 4
    assert [d["recorded_box"] for d in rep.decisions] == [e["box_name"] for e in live]
    assert 0.0 <= rep.agreement <= 1.0
    assert rep.agreement == sum(d["agree"] for d in rep.decisions) / 4
    for d in rep.decisions:
        assert len(d["shadow_scores"]) == 4 and d["shadow_box"] in ("box1", "box2", "box3",
                                                                     "box4")
        assert 0.0 <= d["shadow_predicted_recorded_box"] <= 1.5
        assert d["recorded_policy"] == "random" and d["recorded_scores"] is None
    assert any(d["realized_s"] is not None for d in rep.decisions)
    cam = rep.camera
    assert cam["frames_recomputed"] >= 25 and cam["frames_compared"] >= 20
    assert cam["x_h_error_mean_m"] < 0.05  # the same perception on the same frames
    md = (tmp_path / "shadow" / "shadow.md").read_text()
    assert "agreement with the recorded ones" in md and "x_h recomputed on" in md
    saved = json.loads((tmp_path / "shadow" / "shadow.json").read_text())
    assert saved["decisions"] == rep.decisions
    # the command line, without the camera this time
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "replay", str(DATA), "--shadow",
                        "--policy", "reactive", "--out", str(tmp_path / "cli"),
                        "--no-camera"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.splitlines()[-1])
    assert out["decisions"] == 4 and out["camera"] is None


def _copy(tmp_path, name, camera=True) -> Path:
    d = tmp_path / name
    d.mkdir()
    shutil.copyfile(DATA / FILE, d / FILE)
    if camera:
        shutil.copyfile(DATA / "camera.db3", d / "camera.db3")
    return d


def test_a_cut_session_replays_its_complete_chunks(tmp_path):
    d = _copy(tmp_path, "cut")
    raw = (d / FILE).read_bytes()
    (d / FILE).write_bytes(raw[:int(len(raw) * 0.6)])
    rp = StreamReplay(d)
    assert not rp.complete and "set aside" in rp.partial_tail
    whole = StreamReplay(DATA)
    assert 50 < len(rp.records) < len(whole.records)
    s, _ = _replay(d, tmp_path / "rep")
    assert not s.controller.finished and s.controller.fault_reason is None
    assert read_events(tmp_path / "rep")[-1]["kind"] == "input_ended"
    rep = (tmp_path / "rep" / "samples.csv").read_text()
    assert rep.count("\n") > 10 and (DATA / "live" / "samples.csv").read_text().startswith(rep)
    info = subprocess.run([sys.executable, "-m", "runtime.cli", "streams", str(d)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "set aside" in json.loads(info.stdout)["partial_tail"]


def test_a_missing_camera_recording_is_named(tmp_path):
    d = _copy(tmp_path, "nocam", camera=False)
    with pytest.raises(StreamError, match=r"nocam/session.mcap: manifest.camera.file: the "
                                           r"camera recording 'camera.db3' is missing"):
        StreamReplay(d)
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "replay", str(d)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "camera recording 'camera.db3' is missing" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_session_of_an_incompatible_version_is_refused(tmp_path):
    d = _copy(tmp_path, "v9")
    raw = (d / FILE).read_bytes()
    key = b"\x07\x00\x00\x00version\x01\x00\x00\x003"  # the metadata's "version": "3"
    assert raw.count(key) == 1
    (d / FILE).write_bytes(raw.replace(key, key[:-1] + b"9"))
    with pytest.raises(StreamError, match=r"metadata.version: version '9', written by an "
                                           r"incompatible hrc-cell; this one reads version 3"):
        StreamReplay(d)


def test_the_mcap_library_opens_the_session_and_streams_summarizes_it():
    from mcap.reader import make_reader

    with open(DATA / FILE, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert {"/cell/scene", "/cell/state", "/cell/decision", "/calls/robot.read_latest",
                "/calls/tracker.read_latest"} <= set(topics)
        schemas = summary.schemas
        assert schemas[topics["/cell/scene"].schema_id].name == "foxglove.SceneUpdate"
        assert schemas[topics["/cell/state"].schema_id].encoding == "jsonschema"
        assert summary.statistics.message_count > 500
        md = list(reader.iter_metadata())
        assert md[0].name == "hrc-cell.session" and md[0].metadata["version"] == "3"
        states = [json.loads(m.data) for _, _, m in reader.iter_messages(
            topics=["/cell/state"])]
        decisions = [json.loads(m.data) for _, _, m in reader.iter_messages(
            topics=["/cell/decision"])]
    assert len(states) > 50 and {"picking", "placing"} <= {s["state"] for s in states}
    assert [d["box_name"] for d in decisions] == [
        e["box_name"] for e in read_events(DATA / "live") if e["kind"] == "decision"]
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "streams", str(DATA)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["complete"] and s["calls_by_kind"]["robot.move_l"] > 0 and len(s["decisions"]) == 4
    assert s["camera"]["file"].endswith("camera.db3") and s["camera"]["present"]
