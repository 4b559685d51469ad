"""Every command that takes a model or a data set finds its cell the same way
(runtime/cells.py): a model trained on an integrator's own cell file is added to a registry
without --scenario, as `train` found the cell from the data set's record; a model whose data
set and cell are both gone is refused naming model.json's field."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.cells import cell_of_dataset, cell_of_model, model_data_paths
from runtime.config import scenario_path
from runtime.learning.model import ModelError

PY = [sys.executable, "-m", "runtime.cli"]


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(PY + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def my_model(tmp_path_factory: pytest.TempPathFactory,
             own_cell_text: str) -> tuple[Path, Path, Path]:
    """A cell file of the integrator's (paper-real renamed, one box moved), 4 min of data on
    it and a small model trained on them (train finds the cell from the data set)."""
    d = tmp_path_factory.mktemp("own")
    cell = d / "site" / "my-cell.toml"
    cell.parent.mkdir()
    cell.write_text(own_cell_text)
    out = _cli("collect", "--scenario", str(cell), "--minutes", "4", "--out", str(d / "data"))
    assert out.returncode == 0, out.stderr
    out = _cli("train", "--data", str(d / "data"), "--out", str(d / "model"),
               "--hidden-layers", "2")
    assert out.returncode == 0, out.stderr
    return cell, d / "data", d / "model"


def test_models_add_finds_the_cell_of_the_data_set_the_model_was_trained_on(my_model,
                                                                           tmp_path) -> None:
    cell, data, model = my_model
    assert model_data_paths(json.loads((model / "model.json").read_text())) == [data]
    cfg = cell_of_model(model)
    assert cfg.name == "my-cell" and Path(cfg.source).resolve() == cell.resolve()
    assert cell_of_dataset(data).source == cfg.source  # the same cell as `train` took
    out = _cli("models", "add", "--registry", str(tmp_path / "reg"), str(model))
    assert out.returncode == 0, out.stderr
    assert "added" in out.stdout and "(current)" in out.stdout
    reg = json.loads((tmp_path / "reg" / "registry.json").read_text())
    assert reg["cell"] == "my-cell"
    # evaluate takes the model's cell with no --scenario (not paper-real's)
    out = _cli("evaluate", "--model", str(model), "--policies", "random,greedy", "--runs", "1",
               "--tasks", "3", "--json", str(tmp_path / "e.json"))
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "e.json").read_text())["scenario"] == "my-cell"
    # and the model check takes the data set's cell too, with no --scenario
    out = _cli("models", "check", str(model), "--data", str(data))
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1])["model"] == str(model)


def test_a_model_whose_data_set_is_gone_falls_back_or_is_refused_by_name(my_model,
                                                                         tmp_path) -> None:
    cell, data, model = my_model
    moved = tmp_path / "model"
    shutil.copytree(model, moved)
    meta = json.loads((moved / "model.json").read_text())
    meta["data"]["path"] = str(tmp_path / "gone")
    (moved / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelError) as e:
        cell_of_model(moved)
    msg = str(e.value)
    assert f"{moved / 'model.json'}: scenario:" in msg
    assert "'my-cell' is not a packaged scenario" in msg and str(tmp_path / "gone") in msg
    assert "--scenario" in msg
    out = _cli("models", "add", "--registry", str(tmp_path / "reg"), str(moved))
    assert out.returncode == 2 and "model.json: scenario:" in out.stderr
    assert "Traceback" not in out.stderr
    # --scenario wins
    assert cell_of_model(moved, str(cell)).name == "my-cell"
    # a model of a packaged scenario whose data set is gone: the packaged scenario
    meta["scenario"] = "paper-real"
    (moved / "model.json").write_text(json.dumps(meta))
    assert Path(cell_of_model(moved).source).resolve() == scenario_path("paper-real").resolve()


def test_the_data_sets_of_a_retrained_models_lineage_are_found() -> None:
    meta = {"data": {"path": "a"}, "lineage": {"data": {"sources": [
        {"path": "a"}, {"path": "b"}, {"weight": 1}]}}}
    assert model_data_paths(meta) == [Path("a"), Path("b")]
    assert model_data_paths({}) == []
