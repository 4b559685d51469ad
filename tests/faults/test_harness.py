"""The fault-injection harness on the real writers (tests/faults/harness.py): a child killed
(SIGKILL) at a few hundred byte offsets, by count, of a data set, a session file, a model
registry and a calibration file; each load after the crash keeps every record written whole
and sets aside at most the one being written, saying so. The full sweep (every byte offset)
is bench/faults.py's."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.faults.harness import (  # noqa: E402
    CalibrationWorkload,
    DatasetWorkload,
    _Budget,
    _install,
    crash_points,
    default_workloads,
    run_child,
    sweep,
    trace,
)

COUNTS = {"dataset": 120, "session": 90, "registry": 70, "calibration": 40}


@pytest.fixture
def page_cache_dir(tmp_path):
    """A directory in memory (tmpfs) when there is one: a process killed leaves what it wrote
    in the page cache either way, and the writers' fsyncs cost nothing there."""
    import shutil
    import tempfile

    shm = Path("/dev/shm")
    if not (shm.is_dir() and os.access(shm, os.W_OK)):
        yield tmp_path
        return
    d = Path(tempfile.mkdtemp(prefix="hrc-faults-", dir=shm))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


@pytest.mark.parametrize("name", list(COUNTS))
def test_a_crash_at_any_write_point_loses_at_most_the_record_being_written(page_cache_dir,
                                                                           name):
    w = next(w for w in default_workloads(page_cache_dir) if w.name == name)
    outs = sweep(w, page_cache_dir, count=COUNTS[name], seed=29)
    assert len(outs) == COUNTS[name]
    bad = [(o.kill_at, o.problems) for o in outs if o.problems]
    assert bad == []
    assert max(o.lost for o in outs) <= 1
    # the sweep did reach records: crash points after some were whole, and inside some
    assert sum(o.loaded > 0 for o in outs) >= COUNTS[name] // 4
    assert any(o.started > o.loaded for o in outs)


def test_the_child_dies_at_exactly_the_byte_asked(tmp_path):
    w = CalibrationWorkload()
    tr = trace(w, tmp_path)
    d = tmp_path / "one"
    d.mkdir()
    assert run_child(w, d, 100) == signal.SIGKILL
    # the save's temporary file holds exactly the first 100 bytes; the target was never there
    tmps = [p for p in d.iterdir() if p.name.endswith(".tmp")]
    assert len(tmps) == 1 and tmps[0].stat().st_size == 100
    assert not (d / "camera-to-robot.json").exists()
    assert tr.done("save", tr.bytes) == w.saves and tr.bytes > 4 * 100


def test_the_trace_counts_every_byte_the_writers_wrote(tmp_path):
    w = DatasetWorkload(rows=5)
    tr = trace(w, tmp_path)
    d = tmp_path / "dataset-trace"
    on_disk = sum(p.stat().st_size for p in d.iterdir())
    assert tr.bytes == on_disk  # meta.json, samples.csv, events.jsonl: all through the wrapper
    assert [k for _, k, _ in tr.marks].count("row") == 5


def test_crash_points_are_every_offset_or_a_seeded_draw():
    assert crash_points(10, None) == list(range(10))
    a, b = crash_points(5000, 300, seed=1), crash_points(5000, 300, seed=1)
    assert a == b and len(set(a)) == 300 and a == sorted(a) and 0 <= a[0] and a[-1] < 5000


def test_the_wrapper_passes_other_files_through(tmp_path):
    import builtins
    import io

    real = builtins.open, io.open
    try:
        b = _Budget(None)
        _install(tmp_path / "inside", b)
        (tmp_path / "inside").mkdir()
        with open(tmp_path / "outside.txt", "w") as f:
            f.write("abc")
        with open(tmp_path / "inside" / "x.txt", "w") as f:
            f.write("abcd")
        assert b.count == 4
    finally:
        builtins.open, io.open = real
