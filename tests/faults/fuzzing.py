"""Fuzzed inputs for the project's loaders (Hypothesis): each input ends in a valid object or
in the project's own error naming the file and the field (``file: field: message``), never
in a raw exception or a hang.

Targets (:data:`TARGETS`, name -> (strategy of input bytes, check)): the cell TOML
(:func:`runtime.config.load_config`), the station TOML
(:func:`runtime.controller.settings.load_station`), the camera-to-robot calibration file
(:meth:`drivers.perception.extrinsics.CameraExtrinsics.load`), a model's ``model.json``
(:meth:`runtime.learning.model.SlowdownModel.load`), a data set's ``meta.json``,
``samples.csv`` and ``events.jsonl`` (:func:`runtime.dataset.load_dataset`,
:func:`read_events`) and a session's MCAP file (:func:`drivers.streams.mcapfile.read_session`,
:func:`read_manifest`). The inputs are valid files mutated: truncated, bits flipped, bytes
replaced or inserted, lines deleted, duplicated or swapped, TOML values and JSON fields
replaced with values of other types, MCAP records reordered.

Used by tests/faults/test_fuzz.py (modest example counts, derandomized) and bench/faults.py
(10,000 cases and more).
"""

from __future__ import annotations

import io
import json
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

# --------------------------------------------------------------------------- mutations

TOML_VALUES = ['"x"', '""', "-1", "0", "1e999", "-1e999", "nan", "inf", "[]", '[1, "a"]',
               "{a = 1}", "true", "1979-05-27T07:32:00Z", "07:32:00", "0x10", '"\u00e9"',
               '"' + "z" * 300 + '"', "[[1, 2], [3]]", "1.5", "-0.0", "3", "[0.1, 0.2]",
               "[0.1, 0.2, 0.3]", '["a", "b"]', "{}", "99999999999999999999"]

JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
                         st.floats(allow_nan=True, allow_infinity=True),
                         st.text(max_size=12))
JSON_VALUES = st.recursive(JSON_SCALARS, lambda c: st.lists(c, max_size=4)
                           | st.dictionaries(st.text(max_size=6), c, max_size=4), max_leaves=8)


@st.composite
def mutated_bytes(draw, base: bytes) -> bytes:
    """``base`` with a few byte-level mutations (truncate, flip bits, replace, insert)."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["truncate", "flip", "replace", "insert", "delete"]))
        n = len(data)
        if kind == "truncate":
            del data[draw(st.integers(0, n)):]
        elif n == 0:
            data += draw(st.binary(max_size=8))
        elif kind == "flip":
            i = draw(st.integers(0, n - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "replace":
            i = draw(st.integers(0, n - 1))
            chunk = draw(st.binary(min_size=1, max_size=16))
            data[i:i + len(chunk)] = chunk
        elif kind == "insert":
            i = draw(st.integers(0, n))
            data[i:i] = draw(st.binary(min_size=1, max_size=16))
        else:
            i = draw(st.integers(0, n - 1))
            del data[i:i + draw(st.integers(1, 64))]
    return bytes(data)


@st.composite
def mutated_lines(draw, base: bytes, values: list[str] | None = None) -> bytes:
    """``base`` (a text file) with lines deleted, duplicated, swapped, or (``values``: TOML)
    the value of a ``key = value`` line replaced."""
    lines = base.decode("utf-8").split("\n")
    for _ in range(draw(st.integers(1, 3))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        kind = draw(st.sampled_from(["delete", "duplicate", "swap", "value", "value"]))
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        else:
            keyed = [k for k, ln in enumerate(lines) if "=" in ln and not ln.lstrip()
                     .startswith("#")]
            if not keyed:
                continue
            k = draw(st.sampled_from(keyed))
            key = lines[k].split("=", 1)[0]
            if values is None:
                v = draw(st.text(max_size=10))
            else:
                v = draw(st.sampled_from(values))
            lines[k] = f"{key}= {v}"
    return "\n".join(lines).encode("utf-8")


def _paths(obj, prefix=()) -> list[tuple]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:6]):
            out += _paths(v, prefix + (i,))
    return out


@st.composite
def mutated_json(draw, base: dict) -> bytes:
    """``base`` with a field replaced by a value of any JSON type, deleted, or one added."""
    obj = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(obj) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = obj
        for k in path[:-1]:
            parent = parent[k]
        kind = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if kind == "replace":
            parent[path[-1]] = draw(JSON_VALUES)
        elif kind == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(max_size=8))] = draw(JSON_VALUES)
    return json.dumps(obj).encode("utf-8")  # NaN/Infinity as Python's json writes them


def file_mutations(base: bytes, text: bool = True, json_base: dict | None = None,
                   toml: bool = False):
    """A strategy of mutated versions of one file."""
    strategies = [mutated_bytes(base)]
    if text:
        strategies.append(mutated_lines(base, TOML_VALUES if toml else None))
    if json_base is not None:
        strategies += [mutated_json(json_base), mutated_json(json_base)]
    return st.one_of(*strategies)


# --------------------------------------------------------------------------- checks


class RawException(AssertionError):
    """A loader raised something other than the project's own error (or it did not name the
    file and the field)."""


def own_error(e: BaseException, errors: tuple, path: Path | str) -> None:
    """``e`` must be one of the project's ``errors`` and say ``<file>: <field>: ...`` for a
    file named ``path`` (or inside it, for a directory)."""
    if not isinstance(e, errors):
        raise RawException(f"raw {type(e).__name__}: {e}") from e
    msg = str(e)
    head = msg.split(": ", 2)
    if str(path) not in head[0] or len(head) < 3 or not head[1].strip():
        raise RawException(f"{type(e).__name__} does not say '<file>: <field>: ...' for "
                           f"{path}: {msg!r}") from e


def _write(p: Path, data: bytes) -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


@dataclass
class Bases:
    """The valid files the inputs are mutated from, made once per directory."""

    root: Path
    cell: bytes
    station: bytes
    calibration: dict
    model_json: dict
    model_weights: bytes
    meta: dict
    samples: bytes
    events: bytes
    session: bytes


STATION = b"""[controller]
tick_s = 0.1
robot_stale_s = 0.5
debounce_s = 0.3
autostart = false
box_replacement = "button"
model_check_window = 60
phase_lock_quantile = 0.9

[hmi]
web = true
host = "127.0.0.1"
port = 8765
token = ""

[buttons]
keyboard = true
di_active_low = false
[buttons.keys]
"1" = "op:packing"
"p" = "pause"
[buttons.di]
"0" = "op:packing"

[robot]
host = "192.168.1.10"
tcp_offset = [0, 0, 0.12, 0, 0, 0]

[emulator]
control_port = 30100

[recording]
at_risk_s = 1.0

[perception]
calibration = "camera-to-robot.json"
worker = "process"
nice = 0
"""


def make_bases(root: Path) -> Bases:
    """Valid files of each kind (a small model, a small data set, a short session)."""
    from drivers.perception.extrinsics import CameraExtrinsics, CameraIntrinsics
    from drivers.streams import StreamWriter
    from runtime.config import load_scenario, scenario_path
    from runtime.dataset import DatasetWriter
    from runtime.learning.features import PAPER_FEATURES
    from runtime.learning.model import FORMAT, VERSION, SlowdownModel
    from runtime.learning.network import make_net
    from runtime.scheduling.base import GoalTable

    root.mkdir(parents=True, exist_ok=True)
    cfg = load_scenario("paper-real")
    ops, acts = [a.button for a in cfg.human.areas], [b.name for b in cfg.robot.boxes]
    T = np.eye(4)
    T[:3, 3] = (0.5, -0.2, 1.4)
    cal = CameraExtrinsics(T_base_camera=T, intrinsics=CameraIntrinsics(
        640, 480, 600.0, 600.0, 320.0, 240.0), serial="1", method="fuzz", date="2026-01-01",
        n_samples=10).to_dict()
    meta = {"format": FORMAT, "version": VERSION, "features": list(PAPER_FEATURES),
            "x_mean": [0.0] * len(PAPER_FEATURES), "x_std": [1.0] * len(PAPER_FEATURES),
            "k": 2, "hidden_layers": 1, "hidden_width": 4, "horizon_s": 14.0, "ops": ops,
            "actions": acts, "scenario": cfg.name}
    md = root / "base-model"
    SlowdownModel(meta, make_net(len(PAPER_FEATURES), 2, 1, 4), None,
                  GoalTable(tuple(ops), np.zeros((len(ops), 3)), np.full(len(ops), 0.1))
                  ).save(md)
    dd = root / "base-data"
    w = DatasetWriter(dd, "paper-real", 0.1, ops, acts, sync_s=None)
    w.new_run()
    for i in range(8):
        w.sample(i * 0.1, (0.1, 0.2 + i * 0.01, 0.3), None if i == 2 else (1.0, -0.5, 0.25),
                 (0.5, 0.5, 0.05), i % 2, 0.25 * (i % 5))
        if i % 3 == 2:
            w.event(i * 0.1, "task_end", box=i % 4)
    w.close()
    sd = root / "base-session"
    sw = StreamWriter(sd, {"scenario": "paper-real", "start_time_ns": 1_700_000_000 * 10**9},
                      views=False, chunk_bytes=300)
    for i in range(30):
        sw.call("clock", "now_s", lambda i=i: i * 0.1)
        sw.call("buttons", "poll", lambda: [])
        sw._push()
    sw.close()
    return Bases(root, scenario_path("paper-real").read_bytes(), STATION, cal,
                 json.loads((md / "model.json").read_text()),
                 (md / "model.safetensors").read_bytes(), json.loads((dd / "meta.json")
                                                                     .read_text()),
                 (dd / "samples.csv").read_bytes(), (dd / "events.jsonl").read_bytes(),
                 (sd / "session.mcap").read_bytes())


def _case_dir(b: Bases, name: str) -> Path:
    d = b.root / "cases" / name
    if d.exists():
        for p in sorted(d.rglob("*"), reverse=True):
            p.unlink() if p.is_file() else p.rmdir()
    d.mkdir(parents=True, exist_ok=True)
    return d


def check_cell(b: Bases, data: bytes) -> None:
    from runtime.config import ConfigError, load_config

    p = _write(_case_dir(b, "cell") / "cell.toml", data)
    try:
        load_config(p)
    except Exception as e:  # noqa: BLE001
        own_error(e, (ConfigError,), p)


def check_station(b: Bases, data: bytes) -> None:
    from runtime.config import ConfigError, load_scenario
    from runtime.controller.settings import load_station

    p = _write(_case_dir(b, "station") / "station.toml", data)
    try:
        load_station(p, load_scenario("paper-real"))
    except Exception as e:  # noqa: BLE001
        from drivers.ur.config import URConfigError

        own_error(e, (ConfigError, URConfigError), p)


def check_calibration(b: Bases, data: bytes) -> None:
    from drivers.perception.extrinsics import CameraExtrinsics, ExtrinsicsError

    p = _write(_case_dir(b, "calibration") / "camera-to-robot.json", data)
    try:
        CameraExtrinsics.load(p)
    except Exception as e:  # noqa: BLE001
        own_error(e, (ExtrinsicsError,), p)


def check_model(b: Bases, data: bytes) -> None:
    from runtime.config import load_scenario
    from runtime.learning.model import ModelError, SlowdownModel

    d = _case_dir(b, "model")
    _write(d / "model.safetensors", b.model_weights)
    _write(d / "model.json", data)
    try:
        SlowdownModel.load(d, load_scenario("paper-real"))
    except Exception as e:  # noqa: BLE001
        own_error(e, (ModelError,), d)


def _dataset(b: Bases, meta: bytes, samples: bytes, events: bytes) -> None:
    from runtime.dataset import DatasetError, load_dataset, read_events

    d = _case_dir(b, "dataset")
    _write(d / "meta.json", meta)
    _write(d / "samples.csv", samples)
    _write(d / "events.jsonl", events)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a cut last row or event: said, and allowed
        for fn in (load_dataset, read_events):
            try:
                fn(d)
            except Exception as e:  # noqa: BLE001
                own_error(e, (DatasetError,), d)


def check_meta(b: Bases, data: bytes) -> None:
    _dataset(b, data, b.samples, b.events)


def check_samples(b: Bases, data: bytes) -> None:
    _dataset(b, json.dumps(b.meta).encode(), data, b.events)


def check_events(b: Bases, data: bytes) -> None:
    _dataset(b, json.dumps(b.meta).encode(), b.samples, data)


def check_session(b: Bases, data: bytes) -> None:
    from drivers.streams.errors import StreamError
    from drivers.streams.mcapfile import read_manifest, read_session

    p = _write(_case_dir(b, "session") / "session.mcap", data)
    for fn in (read_session, read_manifest):
        try:
            fn(p)
        except Exception as e:  # noqa: BLE001
            own_error(e, (StreamError,), p)


@st.composite
def reordered_mcap(draw, base: bytes) -> bytes:
    """The session file with its records (after the magic) swapped, duplicated or dropped."""
    from mcap.stream_reader import StreamReader

    bio = io.BytesIO(base)
    bounds = [8]
    try:
        for _ in StreamReader(bio, emit_chunks=True, validate_crcs=False).records:
            bounds.append(bio.tell())
    except Exception:  # noqa: BLE001 (a file already cut: its records so far)
        pass
    recs = [base[a:b] for a, b in zip(bounds, bounds[1:], strict=False)]
    if len(recs) < 2:
        return base
    for _ in range(draw(st.integers(1, 3))):
        i, j = draw(st.integers(0, len(recs) - 1)), draw(st.integers(0, len(recs) - 1))
        kind = draw(st.sampled_from(["swap", "duplicate", "drop"]))
        if kind == "swap":
            recs[i], recs[j] = recs[j], recs[i]
        elif kind == "duplicate":
            recs.insert(j, recs[i])
        elif len(recs) > 1:
            del recs[i]
    tail = base[bounds[-1]:]
    return base[:8] + b"".join(recs) + (tail if draw(st.booleans()) else b"")


def strategies(b: Bases) -> dict[str, tuple[st.SearchStrategy, Callable[[Bases, bytes], None]]]:
    """name -> (a strategy of input files, the check of one)."""
    meta_text = json.dumps(b.meta, indent=2).encode()
    return {
        "cell": (file_mutations(b.cell, toml=True), check_cell),
        "station": (file_mutations(b.station, toml=True), check_station),
        "calibration": (file_mutations(json.dumps(b.calibration, indent=2).encode(),
                                       json_base=b.calibration), check_calibration),
        "model": (file_mutations(json.dumps(b.model_json, indent=2).encode(),
                                 json_base=b.model_json), check_model),
        "meta": (file_mutations(meta_text, json_base=b.meta), check_meta),
        "samples": (file_mutations(b.samples), check_samples),
        "events": (file_mutations(b.events), check_events),
        "session": (st.one_of(mutated_bytes(b.session), reordered_mcap(b.session)),
                    check_session),
    }


TARGETS = ("cell", "station", "calibration", "model", "meta", "samples", "events", "session")


class Hang(BaseException):
    """A case that did not end within its bound (bench/faults.py's alarm)."""


def bounded(fn: Callable[[], None], seconds: float) -> None:
    """Run ``fn`` with an alarm after ``seconds`` (the main thread only): :class:`Hang`."""
    import signal

    def on_alarm(signum, frame):
        raise Hang(f"no result within {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        fn()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)

