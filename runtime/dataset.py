"""The learning dataset: 10 Hz samples of the cell, recorded append-only.

A dataset is a directory::

    meta.json      {"format": "hrc-cell/dataset", "version": 1, "scenario": ..., "dt_s": 0.1,
                    "columns": [...], "ops": [button names, index order],
                    "actions": [box names], "created": ISO-8601,
                    "cell": {"name", "packaged", "path", "sha256"}}   (where the cell came from)
    cell.toml      a copy of the cell description the samples were recorded on
    samples.csv    header line, then one row per sample (columns below), flushed per row
    events.jsonl   one JSON object per line: button presses, task starts/ends, decisions, faults

Columns of ``samples.csv``:

    run        integer id of a continuous recording (targets never cross runs)
    t_s        time of the sample on the cell's clock [s]
    x_r_*      robot TCP position (forward kinematics of the measured joints) [m, base frame]
    x_h_*      human centroid [m, base frame]; empty when the tracker had no fresh estimate
    g_r_*      goal of the robot's current action (a box, or the pick point) [m]
    h_op       index of the current human operation (from the operator's last button press),
               -1 before the first press. The human goal g_h is mu[h_op] of the goal table,
               which is learned from these samples (``goal_table``) and stored with the model.
    s          speed scaling the controller reported, in [0, 1]

Rows are written with a flush after each, so a crash loses at most the row being written; the
reader accepts a final partial row (it warns and drops it) and names the file and line of any
other malformed row. Re-opening after a crash sets a cut last row (or a cut header) aside in
``samples.partial`` (``events.partial``) before appending. On a power cut, what the OS had not
written is at risk: the writer fsyncs the files every ``sync_s`` on a thread of its own
(:class:`drivers.durable.Syncer`; the station's ``[recording] at_risk_s``: by default at most
1 s of samples), and then the rows and events are written (and flushed, each) in order by a
writer thread as they come, not on the caller's (the tick's) thread: a process crash loses
the rows not yet handed to the OS, normally the one being written, during a slow fsync the
few given meanwhile. ``meta.json`` and ``cell.toml`` are replaced whole (temporary file,
fsync, rename).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import queue
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.durable import json_object_line, replace_file, set_aside_partial_tail
from runtime.jsonl import InvalidLine, read_json, read_jsonl

FORMAT = "hrc-cell/dataset"
VERSION = 1
COLUMNS = ("run", "t_s", "x_r_x", "x_r_y", "x_r_z", "x_h_x", "x_h_y", "x_h_z",
           "g_r_x", "g_r_y", "g_r_z", "h_op", "s")
SAMPLES = "samples.csv"
META = "meta.json"
EVENTS = "events.jsonl"
CELL_COPY = "cell.toml"
#: the rows are fsynced this often by default: at most 2 x 0.5 s = 1 s of them at risk on a
#: power cut (the station's ``[recording] at_risk_s``; a process crash loses at most one row)
DEFAULT_SYNC_S = 0.5


class DatasetError(ValueError):
    def __init__(self, path: Path | str, where: str, message: str) -> None:
        self.path = str(path)
        super().__init__(f"{path}: {where}: {message}")


def _fmt(v: float) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.5g}"


class DatasetWriter:
    """Appends samples and events to a dataset directory (created if missing).

    Re-opening an existing dataset continues it: the meta must match (scenario, ops, actions,
    and the cell file's fingerprint when both say it) and the new run ids start after the last
    recorded one.

    ``cell`` (:func:`runtime.config.cell_origin`) says where the cell description came from;
    with it, the file is copied into the dataset as ``cell.toml`` and ``hrc-cell train`` finds
    the cell without being told (:func:`dataset_cell`)."""

    def __init__(self, directory: str | Path, scenario: str, dt_s: float, ops: list[str],
                 actions: list[str], cell: dict | None = None,
                 sync_s: float | None = DEFAULT_SYNC_S) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": VERSION, "scenario": scenario, "dt_s": dt_s,
                "columns": list(COLUMNS), "ops": list(ops), "actions": list(actions),
                "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
        if cell is not None:
            meta["cell"] = dict(cell)
        meta_path = self.dir / META
        samples_path = self.dir / SAMPLES
        self.next_run = 0
        if meta_path.exists():
            old = read_meta(self.dir)
            for k in ("scenario", "ops", "actions", "columns"):
                if old[k] != meta[k]:
                    raise DatasetError(meta_path, k, f"existing dataset has {old[k]!r}, "
                                       f"this recording has {meta[k]!r}; use another directory")
            was, now = (old.get("cell") or {}).get("sha256"), (cell or {}).get("sha256")
            if was and now and was != now:
                raise DatasetError(meta_path, "cell.sha256",
                                   f"this dataset was recorded with another version of the "
                                   f"cell file {cell['path']} (fingerprint {was[:12]}, now "
                                   f"{now[:12]}); record into another directory")
            if samples_path.exists():
                self.next_run = _last_run(samples_path) + 1
        else:
            if cell is not None:
                from runtime.cellgen.draw import source_bytes  # a file's, or a generated cell's

                replace_file(self.dir / CELL_COPY, source_bytes(cell["path"]))
            replace_file(meta_path, json.dumps(meta, indent=2) + "\n")
        # a crash while the header was written leaves a part of it: set aside like a cut row,
        # and only then is it known whether the file still needs its header
        if samples_path.exists():
            set_aside_partial_tail(samples_path)
        events_path = self.dir / EVENTS
        if events_path.exists():
            set_aside_partial_tail(events_path, json_object_line)
        new = not samples_path.exists() or samples_path.stat().st_size == 0
        self._f = open(samples_path, "a", newline="", buffering=1)
        if new:
            self._f.write(",".join(COLUMNS) + "\n")
            self._f.flush()
        self._ev = open(events_path, "a", buffering=1)
        # a power cut: the rows are fsynced by the syncer's thread every sync_s (None: never,
        # and each row written on the caller's thread; the station's [recording] at_risk_s).
        # With it the rows are written, in order, by a writer thread of their own as soon as
        # they come: on ext4 an append waits for the journal commit an fsync started (100+ ms
        # on a busy disk), which must not be the tick's wait
        self._sync = None
        self._q: queue.SimpleQueue | None = None
        self._error: BaseException | None = None
        if sync_s is not None:
            from drivers.durable import Syncer

            self._sync = Syncer(sync_s, name="dataset-sync")
            self._sync.add(self._f)
            self._sync.add(self._ev)
            self._sync.wrote()  # the header, a new file's directory entry
            self._q = queue.SimpleQueue()
            self._writer = threading.Thread(target=self._write_lines, name="dataset-writer",
                                            daemon=True)
            self._writer.start()
        self.rows = 0
        self.run = self.next_run

    def _put(self, f, line: str) -> None:
        if self._q is None:
            f.write(line)
            f.flush()
            return
        if self._error is not None:
            raise DatasetError(self.dir, "(writing)", f"the recorder's writer thread failed: "
                               f"{type(self._error).__name__}: {self._error}")
        self._q.put((f, line))

    def _write_lines(self) -> None:
        assert self._q is not None and self._sync is not None
        while True:
            item = self._q.get()
            if item is None:
                return
            if isinstance(item, threading.Event):  # drain(): all before it is written
                item.set()
                continue
            try:
                f, line = item
                f.write(line)
                f.flush()  # handed to the OS now: a crash of the process keeps it
                self._sync.wrote()
            except BaseException as e:  # a full disk...: said at the next sample and close
                self._error = e
                return

    def drain(self) -> None:
        """Return when every row and event given so far is handed to the OS."""
        if self._q is not None and self._writer.is_alive():
            done = threading.Event()
            self._q.put(done)
            while not done.wait(0.5):
                if not self._writer.is_alive():
                    break

    def new_run(self) -> int:
        """Start a new run id (call when the recording is discontinuous)."""
        self.run = self.next_run
        self.next_run += 1
        return self.run

    def sample(self, t_s: float, x_r, x_h, g_r, h_op: int, s: float) -> None:
        xh = (math.nan,) * 3 if x_h is None else x_h
        fields = [str(self.run), f"{t_s:.3f}", *(_fmt(float(v)) for v in x_r),
                  *(_fmt(float(v)) for v in xh), *(_fmt(float(v)) for v in g_r),
                  str(int(h_op)), f"{s:.4f}"]
        self._put(self._f, ",".join(fields) + "\n")
        self.rows += 1

    def event(self, t_s: float, kind: str, **data) -> None:
        self._put(self._ev, json.dumps({"t_s": round(t_s, 3), "run": self.run, "kind": kind,
                                        **data}) + "\n")

    @property
    def syncer(self):
        """The :class:`drivers.durable.Syncer` (its figures), or None."""
        return self._sync

    def close(self) -> None:
        if self._q is not None and self._writer.is_alive():
            self._q.put(None)  # after every row given: written in order, then the thread ends
            self._writer.join()
        for f in (self._f, self._ev):
            if not f.closed:
                f.flush()
        if self._sync is not None:
            self._sync.close()  # the last fsync, before the files are closed
        for f in (self._f, self._ev):
            if not f.closed:
                f.close()
        if self._error is not None:
            err, self._error = self._error, None
            raise DatasetError(self.dir, "(writing)", f"the recorder's writer thread failed: "
                               f"{type(err).__name__}: {err}")

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _last_run(path: Path) -> int:
    last = -1
    with open(path, newline="") as f:
        next(f, None)
        for line in f:
            head = line.split(",", 1)[0]
            if head.isdigit():
                last = max(last, int(head))
    return last


def read_meta(directory: str | Path) -> dict:
    p = Path(directory) / META
    if not p.exists():
        raise DatasetError(p, "(file)", "missing: not a dataset directory")
    meta = read_json(p, DatasetError)
    if not isinstance(meta, dict):
        raise DatasetError(p, "(root)", "expected a JSON object")
    for k, typ in (("format", str), ("version", int), ("scenario", str), ("dt_s", float | int),
                   ("columns", list), ("ops", list), ("actions", list)):
        if k not in meta:
            raise DatasetError(p, k, "missing field")
        if not isinstance(meta[k], typ):
            raise DatasetError(p, k, f"wrong type {type(meta[k]).__name__}")
    if meta["format"] != FORMAT:
        raise DatasetError(p, "format", f"expected {FORMAT!r}, got {meta['format']!r}")
    if meta["version"] != VERSION:
        raise DatasetError(p, "version", f"unsupported version {meta['version']}")
    return meta


def dataset_cell(directory: str | Path, note=None):
    """The cell a dataset was recorded on, as a :class:`runtime.config.CellConfig`.

    From the meta's ``cell``: the file it names if it is still there unchanged; a packaged
    scenario of that name if the file was the package's (e.g. from another checkout) and is
    unchanged; the dataset's own copy (``cell.toml``) when the file is gone (``note`` is
    called with a sentence saying so). A file changed since the recording is refused with the
    option to pass. Datasets from before ``cell`` was recorded: the packaged scenario of the
    meta's ``scenario`` name. A generated cell (``gen:<seed>``, :mod:`runtime.cellgen`) is
    drawn again from its seed; the copy if the generator draws another cell now."""
    from runtime.cellgen.draw import GENERATED_PREFIX, source_bytes
    from runtime.config import file_sha256, load_config, load_scenario, scenario_names

    d = Path(directory)
    meta = read_meta(d)
    mp = d / META
    cell = meta.get("cell")
    if not isinstance(cell, dict):
        name = meta["scenario"]
        if name in scenario_names():
            return load_scenario(name)
        raise DatasetError(mp, "scenario",
                           f"this dataset was recorded on the cell {name!r}, which is not a "
                           "packaged scenario, and it does not record where the cell's file is "
                           "(recorded before hrc-cell kept that); pass --scenario with the path "
                           "of that cell's TOML file")
    for k in ("path", "sha256"):
        if not isinstance(cell.get(k), str):
            raise DatasetError(mp, f"cell.{k}", "missing or not a string")
    path, sha = Path(cell["path"]), cell["sha256"]
    copy = d / CELL_COPY
    candidates = [path]
    gone = f"the cell file {path} is gone"
    if cell["path"].startswith(GENERATED_PREFIX):
        import hashlib

        if hashlib.sha256(source_bytes(cell["path"])).hexdigest() == sha:
            return load_scenario(cell["path"])
        candidates, gone = [], f"the generator draws another cell for {cell['path']} now"
    if cell.get("packaged"):
        from runtime.config import scenario_path

        if cell.get("name") in scenario_names():
            candidates.append(scenario_path(cell["name"]))
    for c in candidates:
        if not c.is_file():
            continue
        now = file_sha256(c)
        if now == sha:
            return load_config(c)
        hint = (f"pass --scenario {c} to use the file as it is now, or --scenario {copy} for "
                "the cell as recorded") if copy.is_file() else (
                f"pass --scenario {c} to use the file as it is now")
        raise DatasetError(mp, "cell.sha256",
                           f"the cell file {c} has changed since this dataset was recorded "
                           f"(fingerprint {sha[:12]} then, {now[:12]} now); {hint}")
    if copy.is_file():
        if file_sha256(copy) != sha:
            raise DatasetError(copy, "(file)", "does not match the fingerprint in meta.json "
                               "(cell.sha256); pass --scenario with the cell's TOML file")
        if note is not None:
            note(f"{gone}; using the dataset's copy {copy}")
        return load_config(copy)
    raise DatasetError(mp, "cell.path", f"{gone} and the dataset has no copy ({CELL_COPY}); "
                       "pass --scenario with the cell's TOML file")


@dataclass
class Dataset:
    path: Path
    meta: dict
    run: np.ndarray  # (n,) int
    t_s: np.ndarray  # (n,)
    x_r: np.ndarray  # (n, 3)
    x_h: np.ndarray  # (n, 3) nan where missing
    g_r: np.ndarray  # (n, 3)
    h_op: np.ndarray  # (n,) int
    s: np.ndarray  # (n,)
    # (n, 3) the human goal of each sample, when a retraining gives older data the goals of
    # their own time (runtime/learning/selection.py); None: the goal table's mu[h_op]. Never
    # recorded: derived from the samples.
    g_h: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def dt_s(self) -> float:
        return float(self.meta["dt_s"])

    def fingerprint(self) -> str:
        import hashlib

        h = hashlib.sha256()
        for a in (self.run, self.t_s, self.x_r, self.x_h, self.g_r, self.h_op, self.s):
            h.update(np.ascontiguousarray(a).tobytes())
        if self.g_h is not None:
            h.update(np.ascontiguousarray(self.g_h).tobytes())
        return h.hexdigest()[:16]


def load_dataset(directory: str | Path) -> Dataset:
    """Read and validate a dataset directory."""
    d = Path(directory)
    meta = read_meta(d)
    p = d / SAMPLES
    if not p.exists():
        raise DatasetError(p, "(file)", "missing")
    rows: list[list[float]] = []
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        if b"\n" not in raw[e.start:]:  # in the last line, cut or not: like any partial row
            text = raw[:raw.rfind(b"\n") + 1].decode("utf-8", errors="replace") + "\ufffd"
        else:
            raise DatasetError(p, f"line {line}", f"not UTF-8 text: byte "
                               f"0x{raw[e.start]:02x}") from None
    lines = text.split("\n")
    if not lines or not lines[0]:
        raise DatasetError(p, "line 1", "empty file (no header)")
    header = lines[0].split(",")
    if len(lines) == 1 and ",".join(COLUMNS).startswith(lines[0]):
        raise DatasetError(p, "line 1", "cut header: the recording was interrupted before its "
                           "first sample (the dataset has no samples)")
    if tuple(header) != COLUMNS:
        raise DatasetError(p, "line 1", f"header {header} does not match {list(COLUMNS)}")
    body = lines[1:]
    partial = body and body[-1] != ""
    if body and body[-1] == "":
        body = body[:-1]
    ncol = len(COLUMNS)
    for i, line in enumerate(body):
        lineno = i + 2
        is_last = i == len(body) - 1
        parts = line.split(",")
        if len(parts) != ncol or (is_last and partial):
            if is_last and partial:
                warnings.warn(f"{p}: line {lineno}: partial last row dropped (interrupted "
                              f"recording)", stacklevel=2)
                break
            if line == "":
                continue
            raise DatasetError(p, f"line {lineno}", f"expected {ncol} fields, got {len(parts)}")
        try:
            rows.append([float(v) if v != "" else math.nan for v in parts])
        except ValueError:
            bad = next(j for j, v in enumerate(parts) if v and not _isfloat(v))
            raise DatasetError(p, f"line {lineno}, column {COLUMNS[bad]}",
                               f"not a number: {parts[bad]!r}") from None
    if not rows:
        raise DatasetError(p, "(rows)", "the dataset has no samples")
    a = np.array(rows, dtype=float)
    for j, name in enumerate(COLUMNS):
        if name.startswith("x_h"):
            continue
        bad = np.flatnonzero(np.isnan(a[:, j]))
        if bad.size:
            raise DatasetError(p, f"line {bad[0] + 2}, column {name}", "missing value")
    s = a[:, 12]
    bad = np.flatnonzero((s < -1e-6) | (s > 1 + 1e-6))
    if bad.size:
        raise DatasetError(p, f"line {bad[0] + 2}, column s", f"{s[bad[0]]} is outside [0, 1]")
    return Dataset(d, meta, a[:, 0].astype(int), a[:, 1], a[:, 2:5], a[:, 5:8], a[:, 8:11],
                   a[:, 11].astype(int), np.clip(s, 0.0, 1.0))


def _isfloat(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def read_events(directory: str | Path) -> list[dict]:
    p = Path(directory) / EVENTS
    if not p.exists():
        return []
    try:
        out, cut = read_jsonl(p)
    except InvalidLine as e:
        raise DatasetError(p, f"line {e.line_no}", "invalid JSON") from None
    if cut is not None:
        warnings.warn(f"{p}: line {cut}: partial last event dropped", stacklevel=2)
    return out
