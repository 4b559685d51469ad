"""A session's manifest: what a recording needs to be understood and replayed later, written
first into its session file (``drivers.streams``): the versions of hrc-cell and the libraries
it ran with, the cell and station config, the calibration, the model, the start time, the
camera recording beside the file, and the cell's layout (for the scene)."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import platform
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from runtime.config import CellConfig
from runtime.controller.settings import StationConfig
from runtime.hmi.feed import cell_layout

#: the distributions whose versions a manifest records
VERSIONED = ("hrc-cell", "mcap", "foxglove-sdk", "ur-rtde", "pyrealsense2", "mediapipe",
             "numpy", "torch", "python-statemachine")


def _jsonable(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    return v


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _json_file(path: str | Path) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        return {"error": f"{type(e).__name__}: {e}"}


def _text(path: str) -> str | None:
    from runtime.cellgen.draw import source_bytes  # a file's, or a generated cell's (gen:N)

    try:
        return source_bytes(path).decode("utf-8")
    except (OSError, ValueError):  # not there, not UTF-8
        return None


def recorded_cell(meta: dict, session: str | Path, config: str | None = None) -> CellConfig:
    """The cell a session was recorded on: ``config`` if given, else the packaged scenario of
    that name, else the cell file's text the manifest holds (a session is self-contained);
    with the recorded variant."""
    import tomllib

    from runtime.config import ConfigError, load_scenario, parse_config, scenario_names

    name = meta.get("scenario")
    cell = meta.get("cell") or {}
    if config is not None or name in scenario_names():
        cfg = load_scenario(config or name)
    elif cell.get("toml"):
        cfg = parse_config(tomllib.loads(cell["toml"]), f"{session}: manifest.cell.toml")
    else:
        raise ConfigError(str(session), "manifest.scenario", f"{name!r} is not a packaged "
                          "scenario and the manifest holds no cell file: give --config")
    v = (meta.get("session") or {}).get("variant")
    return cfg.with_variant(v) if v in (1, 2) and v != cfg.variant else cfg


def session_manifest(cfg: CellConfig, station: StationConfig, *,
                     model_dir: str | Path | None = None, camera_file: str | None = None,
                     camera_bytes: int | None = None) -> dict:
    """The manifest's descriptive part (the backend adds what a replay needs)."""
    st = _jsonable(station)
    if st.get("hmi", {}).get("token"):
        st["hmi"]["token"] = "(set, not recorded)"
    cal = station.perception.calibration
    now_ns = time.time_ns()
    return {
        "start_time": _dt.datetime.fromtimestamp(now_ns / 1e9, _dt.UTC).isoformat(),
        "start_time_ns": now_ns,
        "versions": versions(),
        "cell": {"name": cfg.name, "source": cfg.source, "toml": _text(cfg.source),
                 "config": _jsonable(cfg)},
        "station": {"source": station.source, "config": st},
        "calibration": None if not cal else {"file": str(cal), "content": _json_file(cal)},
        "model": None if model_dir is None else {
            "dir": str(model_dir), "model_json": _json_file(Path(model_dir) / "model.json")},
        "camera": None if camera_file is None else {"file": camera_file,
                                                    "bytes": camera_bytes},
        "layout": cell_layout(cfg),
    }
