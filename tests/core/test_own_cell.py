"""An integrator's own cell file, outside the package: collect -> train -> evaluate with no
--scenario given to train; a changed or vanished cell file; datasets from before the cell's
origin was recorded."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.config import load_scenario, scenario_path
from runtime.dataset import DatasetError, DatasetWriter, dataset_cell, read_meta

PY = [sys.executable, "-m", "runtime.cli"]


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(PY + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def my_cell(tmp_path_factory: pytest.TempPathFactory, own_cell_text: str) -> tuple[Path, Path]:
    """A cell file of the integrator's (paper-real renamed, one box moved) and 4 min of data."""
    d = tmp_path_factory.mktemp("own")
    cell = d / "site" / "my-cell.toml"
    cell.parent.mkdir()
    cell.write_text(own_cell_text)
    out = _cli("collect", "--scenario", str(cell), "--minutes", "4", "--out", str(d / "data"))
    assert out.returncode == 0, out.stderr
    return cell, d / "data"


def test_collect_train_evaluate_on_a_cell_file_outside_the_package(my_cell, tmp_path) -> None:
    cell, data = my_cell
    meta = read_meta(data)
    assert meta["scenario"] == "my-cell"
    assert meta["cell"]["path"] == str(cell.resolve()) and meta["cell"]["packaged"] is False
    assert (data / "cell.toml").read_text() == cell.read_text()  # the copy, as recorded
    out = _cli("train", "--data", str(data), "--out", str(tmp_path / "model"),
               "--hidden-layers", "3")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["model"] == str(tmp_path / "model")
    out = _cli("evaluate", "--scenario", str(cell), "--model", str(tmp_path / "model"),
               "--policies", "random,greedy", "--runs", "2", "--tasks", "4",
               "--json", str(tmp_path / "e.json"))
    assert out.returncode == 0, out.stderr
    doc = json.loads((tmp_path / "e.json").read_text())
    assert doc["scenario"] == "my-cell"
    assert doc["policies"]["greedy"]["selections"] == 8


def test_a_changed_cell_file_is_noticed_and_the_option_named(my_cell, tmp_path) -> None:
    cell, data = my_cell
    changed = tmp_path / "changed"
    shutil.copytree(data, changed)
    edited = tmp_path / "edited.toml"
    edited.write_text(cell.read_text() + "\n# a box was moved on site\n")
    meta = json.loads((changed / "meta.json").read_text())
    meta["cell"]["path"] = str(edited)
    (changed / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError) as e:
        dataset_cell(changed)
    msg = str(e.value)
    assert "meta.json: cell.sha256" in msg and f"the cell file {edited} has changed" in msg
    assert f"--scenario {edited}" in msg and f"--scenario {changed / 'cell.toml'}" in msg
    out = _cli("train", "--data", str(changed), "--out", str(tmp_path / "m"))
    assert out.returncode == 2 and "has changed since this dataset was recorded" in out.stderr
    assert "Traceback" not in out.stderr


def test_a_vanished_cell_file_falls_back_to_the_datasets_copy(my_cell, tmp_path) -> None:
    cell, data = my_cell
    moved = tmp_path / "moved"
    shutil.copytree(data, moved)
    meta = json.loads((moved / "meta.json").read_text())
    meta["cell"]["path"] = str(tmp_path / "gone" / "my-cell.toml")
    (moved / "meta.json").write_text(json.dumps(meta))
    notes: list[str] = []
    cfg = dataset_cell(moved, note=notes.append)
    assert cfg.name == "my-cell" and cfg.source == str(moved / "cell.toml")
    assert notes and "is gone; using the dataset's copy" in notes[0]
    (moved / "cell.toml").write_text("tampered")
    with pytest.raises(DatasetError, match="cell.toml: .* does not match the fingerprint"):
        dataset_cell(moved)


def test_datasets_without_the_cells_origin(tmp_path) -> None:
    # a packaged scenario's name is still looked up among the packaged ones
    DatasetWriter(tmp_path / "old", "paper-real", 0.1, ["a"], ["b"]).close()
    assert dataset_cell(tmp_path / "old").name == "paper-real"
    DatasetWriter(tmp_path / "own", "my-cell", 0.1, ["a"], ["b"]).close()
    with pytest.raises(DatasetError) as e:
        dataset_cell(tmp_path / "own")
    assert "recorded on the cell 'my-cell', which is not a packaged scenario" in str(e.value)
    assert "pass --scenario with the path of that cell's TOML file" in str(e.value)


def test_a_packaged_cell_is_recorded_as_packaged(tmp_path) -> None:
    from runtime.config import cell_origin

    origin = cell_origin(load_scenario("paper-real"))
    assert origin["packaged"] is True and origin["name"] == "paper-real"
    # a dataset recorded in another checkout names that checkout's file: the package's own
    # scenario of that name is used when it is the same file
    DatasetWriter(tmp_path / "d", "paper-real", 0.1, ["a"], ["b"], cell=origin).close()
    meta = json.loads((tmp_path / "d" / "meta.json").read_text())
    meta["cell"]["path"] = "/elsewhere/runtime/scenarios/paper-real.toml"
    (tmp_path / "d" / "meta.json").write_text(json.dumps(meta))
    cfg = dataset_cell(tmp_path / "d")
    assert cfg.name == "paper-real" and Path(cfg.source) == scenario_path("paper-real")


def test_unknown_scenario_reads_as_a_sentence() -> None:
    with pytest.raises(ValueError) as e:
        load_scenario("my-cell")
    assert str(e.value).startswith("'my-cell' is not a packaged scenario (packaged: ")
    assert str(e.value).endswith("give the path of the cell's TOML file instead")


def test_reopening_with_another_version_of_the_cell_file_is_refused(my_cell, tmp_path) -> None:
    cell, _ = my_cell
    from runtime.config import cell_origin, load_config

    cfg = load_config(cell)
    origin = cell_origin(cfg)
    DatasetWriter(tmp_path / "d", cfg.name, 0.1, ["a"], ["b"], cell=origin).close()
    with pytest.raises(DatasetError, match="another version of the cell file"):
        DatasetWriter(tmp_path / "d", cfg.name, 0.1, ["a"], ["b"],
                      cell={**origin, "sha256": "0" * 64})
