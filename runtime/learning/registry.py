"""The model registry: a directory of immutable model directories, with their lineage and
which one the cell runs.

Layout::

    REGISTRY/
      registry.json    {"format": "hrc-cell/model-registry", "version": 1, "cell": NAME,
                        "ops": [button names], "actions": [box names], "created": ISO-8601}
      log.jsonl        append-only, one JSON object per line, flushed: what happened to the
                       models (added, promoted, rejected, rollback, retrain started/failed,
                       deployed at a task boundary); the registry's state is this log
      models/ID/       one model each (``m0001``, ``m0002``...): model.json, model.safetensors,
                       heatmap.png, written once (files read-only) and never changed
      jobs/ID/         a retraining's job.json, progress.json and log (runtime/learning/retrain.py)
      .incoming/ID/    where a retraining writes its candidate; renamed into models/ when whole

A model's ``model.json`` carries, besides what ``hrc-cell train`` writes, a ``lineage`` object:
``id``, ``parent`` (the model that ran when it was trained; null for an imported one),
``reason`` (``drift``, ``schedule``, ``operator``, or ``import``), ``created``, the data it was
trained on (``data.sources``: per dataset its path, fingerprint and the run / time ranges used,
with the weighting; ``data.fingerprint`` is the training set's), and, for a retrained
candidate, ``validation``: the held-out recent data it was scored on (run and time range,
samples, never seen in training), its MSE there beside the parent's, the margin and the
verdict. The current model is the last promoted one; ``rollback`` returns to the one that was
current before it (a stack: promote pushes, rollback pops). A running cell follows the
registry (runtime/learning/learner.py): a model promoted or rolled back here, by the cell or
by ``hrc-cell models``, is swapped in at the cell's next task boundary.

Every model in a registry is for its cell (the scenario's name, operations and boxes); adding
or promoting a model for another cell is refused, naming the file and the field.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import re
import shutil
import threading
from dataclasses import dataclass
from pathlib import Path

from drivers.durable import fsync_dir, json_object_line, replace_file, set_aside_partial_tail
from runtime.jsonl import InvalidLine, read_json, read_jsonl

FORMAT = "hrc-cell/model-registry"
VERSION = 1
META = "registry.json"
LOG = "log.jsonl"
MODELS = "models"
JOBS = "jobs"
INCOMING = ".incoming"
_ID = re.compile(r"^m(\d{4,})$")


class RegistryError(ValueError):
    """A registry operation that cannot be done (the message names the file or the id)."""


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def cell_of(cfg) -> dict:
    """The identity of a cell a registry is for: the scenario's name, operations, boxes."""
    return {"cell": cfg.name, "ops": [a.button for a in cfg.human.areas],
            "actions": [b.name for b in cfg.robot.boxes]}


@dataclass
class ModelEntry:
    id: str
    status: str  # current, previous, retired, rejected, rolled back, candidate
    parent: str | None
    reason: str
    created: str
    test_mse: float | None
    validation: dict | None

    def to_json(self) -> dict:
        return dict(self.__dict__)


def read_model_meta(model_dir: str | Path) -> dict:
    """A model directory's ``model.json``, or a RegistryError naming the file."""
    mp = Path(model_dir) / "model.json"
    if not mp.exists():
        raise RegistryError(f"{mp}: (file): missing: not a model directory")
    meta = read_json(mp, _error)
    if not isinstance(meta, dict):
        raise RegistryError(f"{mp}: (root): expected a JSON object")
    return meta


def _error(path: str, where: str, message: str) -> RegistryError:
    return RegistryError(f"{path}: {where}: {message}")


class Registry:
    """A model registry on disk (module doc). ``Registry(root)`` opens one;
    :meth:`create` makes one for a cell."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        p = self.root / META
        if not p.exists():
            raise RegistryError(f"{p}: (file): missing: not a model registry (create one with "
                                "`hrc-cell models add --registry DIR MODEL`)")
        meta = read_json(p, _error)
        if not isinstance(meta, dict):
            raise RegistryError(f"{p}: (root): expected a JSON object")
        for k, typ in (("format", str), ("version", int), ("cell", str), ("ops", list),
                       ("actions", list)):
            if not isinstance(meta.get(k), typ):
                raise RegistryError(f"{p}: {k}: missing or wrong type")
        if meta["format"] != FORMAT:
            raise RegistryError(f"{p}: format: expected {FORMAT!r}, got {meta['format']!r}")
        if meta["version"] != VERSION:
            raise RegistryError(f"{p}: version: unsupported version {meta['version']}")
        self.meta = meta

    # ------------------------------------------------------------------ creation
    @classmethod
    def create(cls, root: str | Path, cfg) -> Registry:
        """A new, empty registry for ``cfg``'s cell (an existing one for it is opened)."""
        root = Path(root)
        if (root / META).exists():
            reg = cls(root)
            reg.check_cell(cell_of(cfg), str(root / META))
            return reg
        if root.exists() and any(root.iterdir()):
            raise RegistryError(f"{root}: not empty and not a model registry")
        for sub in (MODELS, JOBS, INCOMING):
            (root / sub).mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": VERSION, **cell_of(cfg), "created": now_iso()}
        replace_file(root / META, json.dumps(meta, indent=2) + "\n")
        return cls(root)

    # ------------------------------------------------------------------ checks
    @property
    def cell(self) -> str:
        return self.meta["cell"]

    def check_cell(self, other: dict, where: str) -> None:
        """``other`` (a model's or a dataset's meta: scenario/cell, ops, actions) must be this
        registry's cell; else a RegistryError naming ``where`` and the field."""
        name = other.get("scenario")  # a model's or a dataset's; the registry's own: "cell"
        if not isinstance(name, str):
            name = other.get("cell")
        if isinstance(name, dict):  # a dataset's cell origin (runtime.config.cell_origin)
            name = name.get("name")
        if name != self.meta["cell"]:
            raise RegistryError(f"{where}: scenario: for cell {name!r}; the registry "
                                f"{self.root} is for cell {self.meta['cell']!r}")
        for k in ("ops", "actions"):
            if list(other.get(k, [])) != list(self.meta[k]):
                raise RegistryError(f"{where}: {k}: {other.get(k)} differ from the registry's "
                                    f"cell {self.meta['cell']!r} ({self.meta[k]})")

    # ------------------------------------------------------------------ the log
    def locked(self) -> contextlib.AbstractContextManager:
        """The registry's lock, across threads and processes (the running cell and
        ``hrc-cell models``): what is read of the state under it and what is then written
        is one step. Re-entrant in one thread; ``flock`` on ``REGISTRY/.lock``, so a process
        killed while holding it lets it go."""
        return _lock_for(self.root)

    _locked = locked

    def record(self, event: str, **data) -> dict:
        """Append one event to the log (flushed and fsynced, under the registry's lock)."""
        rec = {"time": now_iso(), "event": event, **data}
        with self._locked():
            self._append(rec)
        return rec

    def _append(self, rec: dict) -> None:
        p = self.root / LOG
        if p.exists():  # a line cut by a crash is set aside (log.partial), not glued onto
            set_aside_partial_tail(p, json_object_line)
        with open(p, "a", encoding="utf-8") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def log(self) -> list[dict]:
        p = self.root / LOG
        if not p.exists():
            return []
        try:
            return read_jsonl(p)[0]  # a cut last line (a crash while writing it) is dropped
        except InvalidLine as e:
            raise RegistryError(f"{p}: line {e.line_no}: invalid JSON") from None

    def log_size(self) -> int:
        p = self.root / LOG
        return p.stat().st_size if p.exists() else 0

    # ------------------------------------------------------------------ state
    def ids(self) -> list[str]:
        """The models of the registry (added to the log), oldest first."""
        return [e["model"] for e in self.log() if e["event"] == "added"]

    def stack(self, log: list[dict] | None = None) -> list[str]:
        """The current model and those it replaced, bottom first (promote pushes, rollback
        pops)."""
        st: list[str] = []
        for e in self.log() if log is None else log:
            if e["event"] == "promoted":
                st.append(e["model"])
            elif e["event"] == "rollback" and len(st) > 1:
                st.pop()
        return st

    def current(self) -> str | None:
        st = self.stack()
        return st[-1] if st else None

    def previous(self) -> str | None:
        st = self.stack()
        return st[-2] if len(st) > 1 else None

    def model_dir(self, model_id: str) -> Path:
        if model_id not in self.ids():
            known = ", ".join(self.ids()) or "none"
            raise RegistryError(f"{self.root}: unknown model {model_id!r} (known: {known})")
        return self.root / MODELS / model_id

    def model_meta(self, model_id: str) -> dict:
        return read_model_meta(self.model_dir(model_id))

    def entries(self) -> list[ModelEntry]:
        log = self.log()
        st = self.stack(log)
        ever = {e["model"] for e in log if e["event"] == "promoted"}
        rejected = {e["model"] for e in log if e["event"] == "rejected"}
        rolled = {e["from"] for e in log if e["event"] == "rollback" and "from" in e}
        out = []
        for mid in [e["model"] for e in log if e["event"] == "added"]:
            meta = self.model_meta(mid)
            lin = meta.get("lineage", {})
            if st and mid == st[-1]:
                status = "current"
            elif mid in st:
                status = "previous" if mid == st[-2] else "retired"
            elif mid in rolled:
                status = "rolled back"
            elif mid in rejected:
                status = "rejected"
            elif mid in ever:
                status = "retired"
            else:
                status = "candidate"
            out.append(ModelEntry(mid, status, lin.get("parent"), lin.get("reason", "?"),
                                  lin.get("created", "?"), meta.get("test_mse"),
                                  lin.get("validation")))
        return out

    def history(self, model_id: str) -> list[dict]:
        return [e for e in self.log() if model_id in (e.get("model"), e.get("from"),
                                                       e.get("job"))]

    # ------------------------------------------------------------------ changes
    def allocate_id(self) -> str:
        """A new model id, reserved (a job directory is made for it)."""
        with self._locked():
            n = 0
            for sub in (MODELS, JOBS, INCOMING):
                d = self.root / sub
                if d.exists():
                    for p in d.iterdir():
                        m = _ID.match(p.name)
                        if m:
                            n = max(n, int(m.group(1)))
            mid = f"m{n + 1:04d}"
            (self.root / JOBS / mid).mkdir(parents=True)
            return mid

    def job_dir(self, model_id: str) -> Path:
        return self.root / JOBS / model_id

    def incoming_dir(self, model_id: str) -> Path:
        return self.root / INCOMING / model_id

    def add(self, src: str | Path, *, reason: str = "import", by: str = "operator",
            cfg=None) -> str:
        """Copy a model directory into the registry as a new model (checked against the
        registry's cell and, with ``cfg``, loaded against the scenario)."""
        src = Path(src)
        mp = src / "model.json"
        meta = read_model_meta(src)
        self.check_cell(meta, str(mp))
        if cfg is not None:
            from runtime.learning.model import SlowdownModel

            SlowdownModel.load(src, cfg)  # a model that does not load is not added
        mid = self.allocate_id()
        inc = self.incoming_dir(mid)
        shutil.copytree(src, inc)
        meta["lineage"] = {"id": mid, "parent": None, "reason": reason, "created": now_iso(),
                           "imported_from": str(src.resolve()),
                           "data": {"sources": [{"path": meta.get("data", {}).get("path"),
                                                 "fingerprint": meta.get("data", {}).get(
                                                     "fingerprint"),
                                                 "ranges": "all", "weight": 1.0}],
                                    "fingerprint": meta.get("data", {}).get("fingerprint")}}
        replace_file(inc / "model.json", json.dumps(meta, indent=2) + "\n")
        self.commit(mid, verdict="initial", by=by)
        return mid

    def commit(self, model_id: str, *, verdict: str, by: str, **data) -> None:
        """Move a whole candidate from .incoming/ (or one a retraining already renamed into
        models/) into the registry: files read-only, ``added`` in the log."""
        dst = self.root / MODELS / model_id
        inc = self.incoming_dir(model_id)
        with self._locked():
            if model_id in self.ids():
                raise RegistryError(f"{self.root}: {model_id} is already in the registry")
            if not dst.exists():
                if not (inc / "model.json").exists():
                    raise RegistryError(f"{inc}: no candidate model to add")
                _fsync_tree(inc)  # whole on disk before it is renamed into models/
                inc.replace(dst)
                fsync_dir(dst.parent)
            meta = read_model_meta(dst)
            self.check_cell(meta, str(dst / "model.json"))
            for p in dst.iterdir():
                if p.is_file():
                    p.chmod(0o444)
            lin = meta.get("lineage", {})
            self.record("added", model=model_id, parent=lin.get("parent"),
                        reason=lin.get("reason"), verdict=verdict, by=by, **data)

    def discard_incoming(self, model_id: str) -> None:
        """Remove what a failed retraining left in .incoming/ (never anything in models/)."""
        inc = self.incoming_dir(model_id)
        if inc.exists():
            shutil.rmtree(inc, ignore_errors=True)

    def promote(self, model_id: str, *, by: str = "operator", why: str = "",
                trial: bool = False) -> dict:
        """Make ``model_id`` the current model (the cell swaps it in at its next task
        boundary). ``trial``: on trial against the model it replaces, rolled back when it
        fits the cell clearly worse (runtime/learning/trial.py)."""
        with self._locked():  # the current model read and the promotion written: one step
            d = self.model_dir(model_id)
            meta = self.model_meta(model_id)
            self.check_cell(meta, str(d / "model.json"))
            cur = self.current()
            if cur == model_id:
                raise RegistryError(f"{self.root}: {model_id} is already the current model")
            extra = {"trial": True} if trial else {}
            return self.record("promoted", model=model_id, by=by, why=why, replaces=cur,
                               **extra)

    def reject(self, model_id: str, *, why: str, by: str = "validation") -> dict:
        with self._locked():
            self.model_dir(model_id)
            return self.record("rejected", model=model_id, why=why, by=by)

    def rollback(self, *, by: str = "operator", why: str = "",
                 expect_current: str | None = None) -> dict:
        """Return to the model that was current before the current one. ``expect_current``:
        only if that model is still the current one (else a RegistryError): the swap trial's
        rollback of the model it tried, never of one promoted since."""
        with self._locked():  # the stack read and the rollback written: one step
            st = self.stack()
            if expect_current is not None and (not st or st[-1] != expect_current):
                raise RegistryError(f"{self.root}: {expect_current} is not the current model "
                                    f"any more ({st[-1] if st else 'none'} is)")
            if len(st) < 2:
                raise RegistryError(f"{self.root}: nothing to roll back to: "
                                    + ("no current model" if not st else
                                       f"{st[-1]} is the first model promoted"))
            return self.record("rollback", model=st[-2], **{"from": st[-1]}, by=by, why=why)


class _RegistryLock:
    """One registry's lock in this process: a re-entrant thread lock around an exclusive
    ``flock`` held while any thread of the process is inside (flock locks belong to an open
    file, so a second open in the same process would wait for itself)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._rlock = threading.RLock()
        self._depth = 0
        self._f = None

    def __enter__(self) -> _RegistryLock:
        self._rlock.acquire()
        try:
            if self._depth == 0:
                f = open(self.path, "a")  # noqa: SIM115 (closed in __exit__)
                try:
                    fcntl.flock(f, fcntl.LOCK_EX)
                except BaseException:
                    f.close()
                    raise
                self._f = f
            self._depth += 1
        except BaseException:
            self._rlock.release()
            raise
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._depth -= 1
            if self._depth == 0 and self._f is not None:
                f, self._f = self._f, None
                try:
                    fcntl.flock(f, fcntl.LOCK_UN)
                finally:
                    f.close()
        finally:
            self._rlock.release()


_LOCKS: dict[str, _RegistryLock] = {}
_LOCKS_GUARD = threading.Lock()


def _lock_for(root: Path) -> _RegistryLock:
    key = os.path.realpath(root)
    with _LOCKS_GUARD:
        lk = _LOCKS.get(key)
        if lk is None:
            lk = _LOCKS[key] = _RegistryLock(Path(key) / ".lock")
        return lk


def _fsync_tree(d: Path) -> None:
    """fsync every file of a model directory and the directory itself."""
    for p in d.iterdir():
        if p.is_file():
            with open(p, "rb") as f:
                os.fsync(f.fileno())
    fsync_dir(d)
