"""The cell a data set or a model was made on: one way for every command that takes one.

A data set records its cell (``meta.json``'s ``cell``: the file, its hash, and a copy of the
file kept in the data set; :func:`runtime.dataset.dataset_cell` reads it back). A model
records its scenario's name and the data set it was trained on (``model.json``'s ``data.path``,
and for a retrained model the sources of its ``lineage``), so its cell is that data set's
cell; a packaged scenario's name is enough when the data set is gone. An explicit
``--scenario`` / ``--config`` always wins. `train`, `evaluate`, `models add`, `models check`
and `models retrain` call these.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from runtime.config import CellConfig, load_scenario, scenario_names

Note = Callable[[str], None] | None


def cell_of_dataset(directory: str | Path, scenario: str | None = None,
                    note: Note = None) -> CellConfig:
    """``scenario`` (a packaged name or a TOML path) if given, else the cell ``directory``
    was recorded on (:func:`runtime.dataset.dataset_cell`)."""
    if scenario:
        return load_scenario(scenario)
    from runtime.dataset import dataset_cell

    return dataset_cell(directory, note=note)


def model_data_paths(meta: dict) -> list[Path]:
    """The data sets a model's ``model.json`` says it was trained on (its own ``data.path``
    first, then its lineage's sources), as recorded, without duplicates."""
    paths: list[str] = []
    data = meta.get("data")
    if isinstance(data, dict) and isinstance(data.get("path"), str):
        paths.append(data["path"])
    lineage = meta.get("lineage")
    sources = lineage.get("data", {}).get("sources", []) if isinstance(lineage, dict) else []
    for s in sources if isinstance(sources, list) else []:
        if isinstance(s, dict) and isinstance(s.get("path"), str):
            paths.append(s["path"])
    return [Path(p) for p in dict.fromkeys(paths)]


def cell_of_model(model_dir: str | Path, scenario: str | None = None,
                  note: Note = None) -> CellConfig:
    """``scenario`` if given; else the cell of the data set the model was trained on, when it
    is still there and is the model's scenario; else the packaged scenario of the model's
    name. A model of a cell that is neither is refused naming ``model.json``'s field."""
    if scenario:
        return load_scenario(scenario)
    from runtime.learning.model import ModelError

    mp = Path(model_dir) / "model.json"
    try:
        meta = json.loads(mp.read_text())
    except FileNotFoundError:
        raise ModelError(mp, "(file)", "missing: not a model directory") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ModelError(mp, "(file)", f"unreadable: {e}") from None
    if not isinstance(meta, dict):
        raise ModelError(mp, "(root)", "expected a JSON object")
    name = meta.get("scenario")
    if not isinstance(name, str) or not name:
        raise ModelError(mp, "scenario", "missing: pass --scenario with the model's cell")
    from runtime.dataset import META

    tried = []
    for p in model_data_paths(meta):
        if not (p / META).is_file():
            tried.append(str(p))
            continue
        cfg = cell_of_dataset(p, note=note)
        if cfg.name == name:
            return cfg
        tried.append(f"{p} (the cell {cfg.name!r})")
    if name in scenario_names():
        return load_scenario(name)
    where = (f"the data set it was trained on is not there ({', '.join(tried)})" if tried
             else "it names no data set it was trained on")
    raise ModelError(mp, "scenario", f"the model's cell {name!r} is not a packaged scenario "
                     f"and {where}; pass --scenario with the path of the cell's TOML file")
