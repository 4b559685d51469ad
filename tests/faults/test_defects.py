"""The defects the review found (issue 29), each as the user or the crash meets it: a cut
dataset header, a cut line of an append-only log, files that are not UTF-8, files replaced
whole, and two processes acting on one model registry at once."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from runtime.dataset import COLUMNS, DatasetError, DatasetWriter, load_dataset, read_events

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # tests.faults.harness, as bench/faults.py imports it
    sys.path.insert(0, str(ROOT))

from tests.faults.harness import replay_errors, run_concurrent_registry_ops  # noqa: E402

LATIN1 = "name = \"caf\u00e9\"\n".encode("latin-1")  # 0xe9: not UTF-8


def _writer(d: Path, **kw) -> DatasetWriter:
    return DatasetWriter(d, "paper-real", 0.1, ["a", "b"], ["box1", "box2"], **kw)


# --------------------------------------------------------------------------- dataset


def test_a_crash_in_the_header_leaves_a_dataset_that_loads_after_the_next_recording(tmp_path):
    d = tmp_path / "ds"
    _writer(d).close()
    (d / "samples.csv").write_text("run,t_s,x_r")  # killed while the header was written
    with pytest.raises(DatasetError, match="cut header"):
        load_dataset(d)
    w = _writer(d)
    w.new_run()
    w.sample(0.0, (0.1, 0.2, 0.3), None, (0.5, 0.5, 0.05), 0, 1.0)
    w.close()
    ds = load_dataset(d)
    assert len(ds) == 1 and ds.s[0] == 1.0
    assert (d / "samples.csv").read_text().split("\n")[0] == ",".join(COLUMNS)
    assert (d / "samples.partial").read_text() == "run,t_s,x_r\n"  # set aside, byte for byte


def test_a_cut_event_line_is_set_aside_not_glued_onto(tmp_path):
    d = tmp_path / "ds"
    w = _writer(d)
    w.event(0.0, "task_end", box=1)
    w.close()
    with open(d / "events.jsonl", "a") as f:
        f.write('{"t_s": 1.0, "run": 0, "ki')  # killed mid-event
    w = _writer(d)
    w.event(2.0, "task_end", box=2)
    w.close()
    assert [e["box"] for e in read_events(d)] == [1, 2]
    assert (d / "events.partial").read_text() == '{"t_s": 1.0, "run": 0, "ki\n'


def test_the_recorder_fsyncs_on_its_schedule_and_at_close(tmp_path):
    w = _writer(tmp_path / "ds", sync_s=0.05)
    w.new_run()
    for i in range(5):
        w.sample(i * 0.1, (0.1, 0.2, 0.3), None, (0.5, 0.5, 0.05), 0, 1.0)
    w.close()
    sy = w.syncer
    assert sy.syncs >= 1 and sy.error is None and len(sy.fsync_s) == sy.syncs
    assert sy._dirty_since is None  # nothing written after the last fsync
    assert _writer(tmp_path / "other", sync_s=None).syncer is None


def test_meta_json_is_replaced_whole(tmp_path):
    d = tmp_path / "ds"
    _writer(d).close()
    assert json.loads((d / "meta.json").read_text())["scenario"] == "paper-real"
    assert sorted(p.name for p in d.iterdir()) == ["events.jsonl", "meta.json", "samples.csv"]


# --------------------------------------------------------------------------- not UTF-8


def test_a_cell_file_that_is_not_utf8_names_the_file(tmp_path, capsys):
    from runtime.cli import main
    from runtime.config import ConfigError, load_config

    p = tmp_path / "cell.toml"
    p.write_bytes(LATIN1)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert str(p) in str(ei.value) and "(file)" in str(ei.value)
    assert "not UTF-8" in str(ei.value) and "0xe9" in str(ei.value) and "line 1" in str(ei.value)
    rc = main(["collect", "--scenario", str(p), "--minutes", "0.1", "--out",
               str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc != 0 and str(p) in err and "not UTF-8" in err and "codec" not in err


def test_a_station_and_a_calibration_config_that_are_not_utf8_name_the_file(tmp_path):
    from calibration.config import CalibConfigError
    from calibration.config import load_config as load_calib_config
    from runtime.config import ConfigError
    from runtime.controller.settings import load_station

    p = tmp_path / "station.toml"
    p.write_bytes(LATIN1)
    with pytest.raises(ConfigError, match=rf"{p}: \(file\): not UTF-8"):
        load_station(p)
    with pytest.raises(CalibConfigError, match="not UTF-8") as ei:
        load_calib_config(p)
    assert str(p) in str(ei.value)


def test_json_files_that_are_not_utf8_name_the_file(tmp_path):
    from drivers.perception.extrinsics import CameraExtrinsics, ExtrinsicsError
    from runtime.learning.model import ModelError, SlowdownModel
    from runtime.learning.registry import Registry, RegistryError, read_model_meta

    bad = b'{"format": "caf\xe9"}'
    for sub in ("model", "registry", "dataset", "calib"):
        (tmp_path / sub).mkdir()
    (tmp_path / "model" / "model.json").write_bytes(bad)
    (tmp_path / "registry" / "registry.json").write_bytes(bad)
    (tmp_path / "dataset" / "meta.json").write_bytes(bad)
    (tmp_path / "calib" / "camera-to-robot.json").write_bytes(bad)
    cases = [(lambda: SlowdownModel.load(tmp_path / "model"), ModelError, "model/model.json"),
             (lambda: read_model_meta(tmp_path / "model"), RegistryError, "model/model.json"),
             (lambda: Registry(tmp_path / "registry"), RegistryError, "registry.json"),
             (lambda: load_dataset(tmp_path / "dataset"), DatasetError, "meta.json"),
             (lambda: CameraExtrinsics.load(tmp_path / "calib" / "camera-to-robot.json"),
              ExtrinsicsError, "camera-to-robot.json")]
    for fn, err, name in cases:
        with pytest.raises(err) as ei:
            fn()
        assert name in str(ei.value) and "UTF-8" in str(ei.value), ei.value


def test_a_log_line_that_is_not_utf8_is_a_cut_line_at_the_end_and_an_error_before(tmp_path):
    from runtime.jsonl import InvalidLine, read_jsonl

    p = tmp_path / "log.jsonl"
    p.write_bytes(b'{"a": 1}\n{"a": "\xe9"}\n')
    assert read_jsonl(p) == ([{"a": 1}], 2)
    p.write_bytes(b'{"a": "\xe9"}\n{"a": 1}\n')
    with pytest.raises(InvalidLine, match="line 1"):
        read_jsonl(p)


# --------------------------------------------------------------------------- registry


def _fake_model(d: Path, cfg) -> Path:
    from runtime.learning.registry import cell_of

    d.mkdir(parents=True)
    c = cell_of(cfg)
    (d / "model.json").write_text(json.dumps({"scenario": c["cell"], "ops": c["ops"],
                                              "actions": c["actions"]}))
    return d


@pytest.fixture
def small_registry(tmp_path):
    from runtime.config import load_scenario
    from runtime.learning.registry import Registry

    cfg = load_scenario("paper-real")
    reg = Registry.create(tmp_path / "reg", cfg)
    src = _fake_model(tmp_path / "src", cfg)
    for _ in range(3):
        reg.add(src, by="test")
    reg.promote("m0001", by="test")
    return reg, src


def test_a_cut_log_line_is_set_aside_when_the_next_event_is_written(small_registry):
    from runtime.learning.registry import Registry

    reg, _ = small_registry
    with open(reg.root / "log.jsonl", "a") as f:
        f.write('{"time": "x", "event": "prom')  # killed mid-record
    reg.promote("m0002", by="test")
    again = Registry(reg.root)
    assert again.current() == "m0002" and again.stack() == ["m0001", "m0002"]
    assert (reg.root / "log.partial").read_text() == '{"time": "x", "event": "prom\n'


def test_registry_json_and_model_json_are_replaced_whole(small_registry):
    reg, _ = small_registry
    names = sorted(p.name for p in reg.root.iterdir())
    assert names == [".incoming", ".lock", "jobs", "log.jsonl", "models", "registry.json"]
    assert not list((reg.root / ".incoming").iterdir())
    assert json.loads((reg.root / "models" / "m0002" / "model.json").read_text())[
        "lineage"]["id"] == "m0002"


def test_two_processes_acting_at_once_leave_a_log_that_replays_to_the_state(small_registry):
    from runtime.learning.registry import Registry

    reg, _ = small_registry
    ops = run_concurrent_registry_ops(reg.root, 150)
    log = Registry(reg.root).log()
    assert ops >= 100 and len(log) >= 4 + ops
    assert replay_errors(log) == []
    # each rollback names the model it leaves: the current one when it was written
    assert sum(e["event"] == "rollback" for e in log) >= 20


def test_the_trial_rolls_back_only_the_model_it_tried(small_registry):
    from runtime.learning.registry import RegistryError

    reg, _ = small_registry
    reg.promote("m0002", by="cell", trial=True)
    reg.promote("m0003", by="operator")  # promoted meanwhile: the trial's rollback refused
    with pytest.raises(RegistryError, match="m0002 is not the current model any more"):
        reg.rollback(by="trial", expect_current="m0002")
    assert reg.current() == "m0003"
    assert reg.rollback(by="trial", expect_current="m0003")["model"] == "m0002"


def test_the_lock_is_one_across_threads_and_reentrant(small_registry):
    import threading

    reg, _ = small_registry
    going = threading.Event()

    def other() -> None:
        going.set()
        reg.record("other")

    with reg.locked():
        with reg.locked():  # re-entrant in one thread
            reg.record("note")
        t = threading.Thread(target=other)
        t.start()
        going.wait(30)
        for i in range(20):  # the other thread's record waits until the lock is let go
            reg.record("inside", i=i)
    t.join(30)
    events = [e["event"] for e in reg.log()]
    assert events[-22:] == ["note"] + ["inside"] * 20 + ["other"]
    assert os.path.exists(reg.root / ".lock")


def test_a_log_record_that_lacks_only_its_newline_is_kept_and_ended(small_registry):
    from runtime.learning.registry import Registry

    reg, _ = small_registry
    n = len(reg.log())
    with open(reg.root / "log.jsonl", "a") as f:  # killed between the record and its newline
        f.write(json.dumps({"time": "x", "event": "note", "by": "test"}))
    assert len(Registry(reg.root).log()) == n + 1  # the reader keeps it
    reg.record("next")
    log = Registry(reg.root).log()
    assert [e["event"] for e in log[-2:]] == ["note", "next"] and len(log) == n + 2
    assert not (reg.root / "log.partial").exists()
