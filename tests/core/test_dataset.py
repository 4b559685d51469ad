"""The dataset: append-only writing, re-opening, and clear errors on bad files."""

import json

import numpy as np
import pytest

from runtime.dataset import COLUMNS, DatasetError, DatasetWriter, load_dataset, read_events


def _write(d, runs=2, n=30):
    w = DatasetWriter(d, "paper-real", 0.1, ["a", "b"], ["box1", "box2"])
    for _ in range(runs):
        w.new_run()
        for i in range(n):
            x_h = None if i == 3 else (1.0, 2.0, 0.25)
            w.sample(i * 0.1, (0.1, 0.2, 0.3), x_h, (0.5, 0.5, 0.05), i % 2, 0.25 * (i % 5))
        w.event(n * 0.1, "task_end", box=1)
    w.close()
    return w


def test_roundtrip(tmp_path):
    _write(tmp_path / "ds")
    ds = load_dataset(tmp_path / "ds")
    assert len(ds) == 60 and set(ds.run) == {0, 1}
    assert np.isnan(ds.x_h[3]).all() and not np.isnan(ds.x_h[4]).any()
    assert ds.s.max() == 1.0 and ds.h_op[1] == 1
    assert read_events(tmp_path / "ds")[0]["kind"] == "task_end"


def test_reopen_continues_run_ids(tmp_path):
    _write(tmp_path / "ds")
    _write(tmp_path / "ds", runs=1)
    ds = load_dataset(tmp_path / "ds")
    assert len(ds) == 90 and set(ds.run) == {0, 1, 2}


def test_reopen_with_other_ops_is_refused(tmp_path):
    _write(tmp_path / "ds")
    with pytest.raises(DatasetError, match="ops"):
        DatasetWriter(tmp_path / "ds", "paper-real", 0.1, ["x"], ["box1", "box2"])


def test_partial_last_row_is_dropped_with_a_warning(tmp_path):
    _write(tmp_path / "ds")
    p = tmp_path / "ds" / "samples.csv"
    with open(p, "a") as f:
        f.write("1,9.9,0.1,0.2")  # a crash mid-row
    with pytest.warns(UserWarning, match="partial last row"):
        ds = load_dataset(tmp_path / "ds")
    assert len(ds) == 60
    # appending after the crash keeps every complete row, sets the fragment aside byte for
    # byte, and starts the new rows on their own line
    _write(tmp_path / "ds", runs=1)
    assert len(load_dataset(tmp_path / "ds")) == 90
    assert (tmp_path / "ds" / "samples.partial").read_text() == "1,9.9,0.1,0.2\n"


def test_corrupt_row_names_file_line_and_column(tmp_path):
    _write(tmp_path / "ds")
    p = tmp_path / "ds" / "samples.csv"
    lines = p.read_text().splitlines()
    parts = lines[5].split(",")
    parts[COLUMNS.index("s")] = "fast"
    lines[5] = ",".join(parts)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"samples\.csv: line 6, column s: not a number"):
        load_dataset(tmp_path / "ds")


def test_empty_and_missing(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset directory"):
        load_dataset(tmp_path)
    w = DatasetWriter(tmp_path / "e", "paper-real", 0.1, ["a"], ["b"])
    w.close()
    with pytest.raises(DatasetError, match="no samples"):
        load_dataset(tmp_path / "e")
    meta = json.loads((tmp_path / "e" / "meta.json").read_text())
    del meta["dt_s"]
    (tmp_path / "e" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="dt_s: missing field"):
        load_dataset(tmp_path / "e")


def test_scaling_out_of_range_is_refused(tmp_path):
    w = DatasetWriter(tmp_path / "d", "paper-real", 0.1, ["a"], ["b"])
    w.sample(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0, 1.5)
    w.close()
    with pytest.raises(DatasetError, match="outside"):
        load_dataset(tmp_path / "d")
