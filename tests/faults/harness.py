"""Fault injection: a child process writes through the real writers and is SIGKILLed after
exactly N bytes, N swept over every write point; then the files are reopened and loaded.

Each *workload* writes one kind of file the way the product does: a data set
(:class:`runtime.dataset.DatasetWriter`: ``meta.json`` and ``cell.toml`` replaced whole, the
header, rows, events, with its fsync schedule), a session file
(:class:`drivers.streams.StreamWriter`: the MCAP header, metadata, chunks written by its own
thread), a model registry (``registry.json``, the models' ``model.json`` replaced whole, the
log's records, promotions and rollbacks) and a calibration file
(:meth:`drivers.perception.extrinsics.CameraExtrinsics.save` over the previous one).

The child is forked from this process (the modules are imported once), replaces ``open`` for
files under its directory with a wrapper that counts the bytes handed to ``write`` across all
of them and, at byte N, writes the part of that write before N, flushes it to the OS and kills
its own process with SIGKILL (mid-row, mid-chunk, mid-JSON: every byte offset is a crash
point). A first run without a kill traces where each record (a row, an event, a chunk, a log
record, a replaced file) ends. After a kill :func:`check` reopens and loads what is there and
says what is wrong: every record whose last byte was written must load; at most the record
being written is set aside, and then it is said so (the reader's warning, a ``.partial``
file, ``partial_tail``); a file replaced whole is the old one or the new one; the registry's
log replays to its state; a writer reopened on the remains continues it.

Used by tests/faults/test_harness.py (a few hundred crash points, by count) and by
``bench/faults.py`` (every byte offset).
"""

from __future__ import annotations

import builtins
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# --------------------------------------------------------------------------- the child


class _Budget:
    """The bytes written so far by the child (all files), and where to die."""

    def __init__(self, kill_at: int | None) -> None:
        self.kill_at = kill_at
        self.count = 0
        self.marks: list[tuple[int, str, int]] = []

    def mark(self, kind: str, i: int = 0) -> None:
        self.marks.append((self.count, kind, i))


class _KillingFile:
    """A file object that dies (SIGKILL) when the budget's byte N would be passed."""

    def __init__(self, f, budget: _Budget) -> None:
        self._f, self._b = f, budget

    def write(self, data):
        raw = data if isinstance(data, bytes | bytearray | memoryview) else \
            str(data).encode("utf-8")
        raw = bytes(raw)
        b = self._b
        if b.kill_at is not None and b.count + len(raw) > b.kill_at:
            part = raw[:b.kill_at - b.count]
            if isinstance(self._f, io.TextIOBase):
                self._f.flush()
                self._f.buffer.write(part)
                self._f.buffer.flush()
            else:
                self._f.write(part)
                self._f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        b.count += len(raw)
        return self._f.write(data)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._f.close()

    def __iter__(self):
        return iter(self._f)

    def __getattr__(self, name: str):
        return getattr(self._f, name)


def _install(directory: Path, budget: _Budget) -> None:
    real_open = builtins.open
    root = str(directory.resolve())

    def counting_open(file, mode="r", *args, **kw):
        f = real_open(file, mode, *args, **kw)
        if isinstance(file, int) or not any(c in mode for c in "wax+"):
            return f
        if not os.path.realpath(os.fspath(file)).startswith(root):
            return f
        return _KillingFile(f, budget)

    builtins.open = counting_open
    io.open = counting_open


def run_child(workload: Workload, directory: Path, kill_at: int | None,
              trace: Path | None = None) -> int | None:
    """Fork a child that runs ``workload`` in ``directory``, killed at byte ``kill_at``
    (None: not killed; ``trace`` gets its marks and byte count). Returns the signal that
    ended the child (SIGKILL), or None when it ran to its end."""
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        code = 1
        try:
            budget = _Budget(kill_at)
            _install(directory, budget)
            workload.write(directory, budget.mark)
            if trace is not None:
                with io.FileIO(str(trace), "w") as f:  # not through the wrapper
                    f.write(json.dumps({"bytes": budget.count,
                                        "marks": budget.marks}).encode())
            code = 0
        except BaseException as e:  # noqa: BLE001 (reported by the exit code)
            try:
                os.write(2, f"fault child: {type(e).__name__}: {e}\n".encode())
            except OSError:
                pass
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        return os.WTERMSIG(status)
    if os.WEXITSTATUS(status) != 0:
        raise RuntimeError(f"{workload.name}: the child failed (exit {os.WEXITSTATUS(status)}) "
                           f"at kill_at={kill_at}")
    return None


# --------------------------------------------------------------------------- workloads


@dataclass
class Trace:
    bytes: int
    marks: list[tuple[int, str, int]]

    def done(self, kind: str, n: int) -> int:
        """How many records of ``kind`` had their last byte written by byte ``n``."""
        return sum(1 for off, k, _ in self.marks if k == kind and off <= n)

    def started(self, kind: str, n: int) -> int:
        """... and the one being written at byte ``n``, if any of its bytes were."""
        prev = 0
        for off, k, _ in self.marks:
            if off > n:
                return self.done(kind, n) + (1 if k == kind and n > prev else 0)
            prev = off
        return self.done(kind, n)


@dataclass
class Outcome:
    """What one crash point gave: ``problems`` (empty: it loaded as it must), the records
    that loaded, those started, and whether what was set aside was said."""

    workload: str
    kill_at: int
    problems: list[str] = field(default_factory=list)
    loaded: int = 0
    started: int = 0

    @property
    def lost(self) -> int:
        """Records started (their first byte written) that did not load: at most the one
        being written."""
        return max(0, self.started - self.loaded)


class Workload:
    name = "?"

    def write(self, d: Path, mark: Callable[..., None]) -> None:
        raise NotImplementedError

    def check(self, d: Path, tr: Trace, n: int) -> Outcome:
        raise NotImplementedError


OPS, BOXES = ["a", "b"], ["box1", "box2"]


class DatasetWorkload(Workload):
    """meta.json, the cell's copy, the header, rows and events (the controller's order)."""

    name = "dataset"

    def __init__(self, rows: int = 60, cell: Path | None = None) -> None:
        self.rows, self.cell = rows, cell

    def _origin(self) -> dict | None:
        if self.cell is None:
            return None
        import hashlib

        return {"name": "paper-real", "packaged": False, "path": str(self.cell),
                "sha256": hashlib.sha256(self.cell.read_bytes()).hexdigest()}

    def _writer(self, d: Path):
        from runtime.dataset import DatasetWriter

        return DatasetWriter(d, "paper-real", 0.1, OPS, BOXES, cell=self._origin(),
                             sync_s=0.01)

    @staticmethod
    def row(i: int) -> tuple:
        return (i * 0.1, (0.1 + i, 0.2, 0.3), None if i % 3 == 0 else (1.0, -0.5 * i, 0.25),
                (0.5, 0.5, 0.05), i % 2, round((i % 5) / 4, 4))

    def write(self, d: Path, mark) -> None:
        w = self._writer(d)
        mark("opened")
        w.new_run()
        for i in range(self.rows):
            w.sample(*self.row(i))
            w.drain()  # written by the writer's thread: the mark after its bytes
            mark("row", i)
            if i % 4 == 3:
                w.event(i * 0.1, "task_end", box=i)
                w.drain()
                mark("event", i)
        w.close()

    def check(self, d: Path, tr: Trace, n: int) -> Outcome:
        from runtime.dataset import DatasetError, load_dataset, read_events

        out = Outcome(self.name, n, started=tr.started("row", n))
        done = tr.done("row", n)
        cut_row = tr.started("row", n) > done
        # as the crash left it
        with warnings.catch_warnings(record=True) as ws:
            warnings.simplefilter("always")
            try:
                ds = load_dataset(d)
                got = len(ds)
            except DatasetError as e:
                got = 0
                if done > 0:
                    out.problems.append(f"{done} rows were written, load_dataset: {e}")
            except Exception as e:  # noqa: BLE001
                out.problems.append(f"raw {type(e).__name__}: {e}")
                return out
            try:
                ev = read_events(d)
            except Exception as e:  # noqa: BLE001
                out.problems.append(f"read_events: {type(e).__name__}: {e}")
                ev = []
        said = any("partial" in str(w.message) for w in ws)
        if got != done:
            out.problems.append(f"{done} rows whole on disk, {got} loaded")
        if cut_row and got == done and done > 0 and not said:
            out.problems.append("a cut row was dropped without a warning")
        if len(ev) not in (tr.done("event", n), tr.started("event", n)):
            out.problems.append(f"{tr.done('event', n)} events written, {len(ev)} read")
        out.loaded = got
        # the writer reopened on the remains continues the data set
        try:
            w = self._writer(d)
            w.new_run()
            w.sample(*self.row(99))
            w.event(9.9, "after_crash")
            w.close()
            ds = load_dataset(d)
        except Exception as e:  # noqa: BLE001
            out.problems.append(f"reopened: {type(e).__name__}: {e}")
            return out
        want = [self.row(i)[0] for i in range(done)] + [self.row(99)[0]]
        if not np.allclose(ds.t_s, want):
            out.problems.append(f"after reopening: t_s {list(ds.t_s)} != {want}")
        if read_events(d)[-1]["kind"] != "after_crash":
            out.problems.append("after reopening: the new event is not the last")
        if cut_row and not (d / "samples.partial").exists():
            out.problems.append("the cut row was not set aside in samples.partial")
        return out


class SessionWorkload(Workload):
    """The MCAP session file: header, metadata, chunks closed by the writer's thread."""

    name = "session"

    def __init__(self, ticks: int = 40, chunk_bytes: int = 400) -> None:
        self.ticks, self.chunk_bytes = ticks, chunk_bytes

    def write(self, d: Path, mark) -> None:
        from drivers.streams import StreamWriter

        w = StreamWriter(d, {"scenario": "x", "start_time_ns": 1_700_000_000_000_000_000},
                         views=False, chunk_bytes=self.chunk_bytes, flush_s=1e9, sync_s=None)
        for i in range(self.ticks):
            w.call("clock", "now_s", lambda i=i: i * 0.1)
            w.call("buttons", "poll", lambda: [])
            w._push()  # what the tick hands the writer's thread at its end
        w.close()
        mark("closed")

    def chunks(self, d: Path) -> list[tuple[int, int]]:
        """(end offset, calls in it) of each chunk of a whole file."""
        from mcap.records import Chunk
        from mcap.stream_reader import StreamReader, breakup_chunk

        raw = (d / "session.mcap").read_bytes()
        bio = io.BytesIO(raw)
        out = []
        for rec in StreamReader(bio, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                k = sum(1 for r in breakup_chunk(rec) if type(r).__name__ == "Message")
                out.append((bio.tell(), k))
        return out

    def check(self, d: Path, tr: Trace, n: int) -> Outcome:
        from drivers.streams.errors import StreamError
        from drivers.streams.mcapfile import read_session

        chunks, head = tr.chunks, tr.header_end  # type: ignore[attr-defined]
        whole = [k for end, k in chunks if end <= n]
        last_end = max([head] + [end for end, _ in chunks if end <= n])
        # the records are the chunks: those whole, and the one being written; after the last
        # chunk, the clean close's summary (its loss loses no message)
        data_end = max([head] + [end for end, _ in chunks])
        cut_chunk = last_end < n < data_end
        out = Outcome(self.name, n, started=len(whole) + (1 if cut_chunk else 0))
        p = d / "session.mcap"
        try:
            got = read_session(p)
        except StreamError as e:
            if n >= head:
                out.problems.append(f"the header was whole, read_session: {e}")
            return out
        except Exception as e:  # noqa: BLE001
            out.problems.append(f"raw {type(e).__name__}: {e}")
            return out
        if len(got.messages) != sum(whole):
            out.problems.append(f"{sum(whole)} messages in whole chunks, "
                                f"{len(got.messages)} read")
            out.loaded = 0
        else:
            out.loaded = len(whole)
        seqs = sorted(m.sequence for m in got.messages)  # grouped by channel within a chunk
        if seqs != list(range(1, len(seqs) + 1)):
            out.problems.append("the calls read are not the first ones")
        if cut_chunk and got.partial_tail is None:
            out.problems.append(f"{p.stat().st_size - last_end} bytes of a chunk after the "
                                "last whole one, nothing said")
        return out


class RegistryWorkload(Workload):
    """registry.json, models added (model.json replaced), promotions, rollbacks, notes."""

    name = "registry"

    def __init__(self, cfg, src: Path) -> None:
        """``src``: where the model imported is made (the same for every crash point: its
        path is in the models' lineage)."""
        from runtime.learning.registry import cell_of

        self.cfg, self.src = cfg, src
        if not src.exists():
            src.mkdir(parents=True)
            c = cell_of(cfg)
            (src / "model.json").write_text(json.dumps(
                {"scenario": c["cell"], "ops": c["ops"], "actions": c["actions"],
                 "data": {"fingerprint": "f"}}))

    def write(self, d: Path, mark) -> None:
        from runtime.learning.registry import Registry

        src = self.src
        reg = Registry.create(d / "reg", self.cfg)
        mark("created")
        for _ in range(2):
            reg.add(src, by="fault")
            mark("log")
        reg.promote("m0001", by="fault")
        mark("log")
        reg.promote("m0002", by="fault")
        mark("log")
        reg.rollback(by="fault")
        mark("log")
        reg.add(src, by="fault")
        mark("log")
        reg.promote("m0003", by="fault", trial=True)
        mark("log")
        reg.rollback(by="trial", expect_current="m0003")
        mark("log")

    def check(self, d: Path, tr: Trace, n: int) -> Outcome:
        from runtime.learning.registry import Registry, RegistryError

        out = Outcome(self.name, n, started=tr.started("log", n))
        done = tr.done("log", n)
        try:
            reg = Registry(d / "reg")
        except RegistryError as e:
            if tr.done("created", n):
                out.problems.append(f"created, Registry(): {e}")
            return out
        except Exception as e:  # noqa: BLE001
            out.problems.append(f"raw {type(e).__name__}: {e}")
            return out
        try:
            log = reg.log()
            out.loaded = len(log)
            # the record being written loads too when only its newline was missing
            if out.loaded not in (done, out.started):
                out.problems.append(f"{done} log records written, {out.loaded} read")
            out.problems += replay_errors(log)
            for e in reg.entries():  # each added model's model.json whole
                if e.id not in reg.ids():
                    out.problems.append(f"{e.id} listed, not added")
            reg.record("after_crash", by="fault")  # a cut record set aside, not glued onto
            again = Registry(d / "reg").log()
            if len(again) != out.loaded + 1 or again[-1]["event"] != "after_crash":
                out.problems.append("the record after the crash is not read back last")
            if out.started > done and not (d / "reg" / "log.partial").exists():
                if (d / "reg" / "log.jsonl").exists() and \
                        not (d / "reg" / "log.jsonl").read_bytes().endswith(b"\n"):
                    out.problems.append("a cut log record was not set aside")
        except Exception as e:  # noqa: BLE001
            out.problems.append(f"{type(e).__name__}: {e}")
        return out


class CalibrationWorkload(Workload):
    """A camera-to-robot file saved again and again over itself (a new solve each time)."""

    name = "calibration"
    saves = 4

    @staticmethod
    def ext(k: int):
        from drivers.perception.extrinsics import CameraExtrinsics, CameraIntrinsics

        T = np.eye(4)
        T[:3, 3] = (0.1 * k, 0.2, 1.5)
        return CameraExtrinsics(T_base_camera=T, intrinsics=CameraIntrinsics(
            640, 480, 600.0, 600.0, 320.0, 240.0), serial=str(k), method="fault",
            date="2026-01-01", n_samples=k + 3)

    def write(self, d: Path, mark) -> None:
        for k in range(self.saves):
            self.ext(k).save(d / "camera-to-robot.json")
            mark("save", k)

    def check(self, d: Path, tr: Trace, n: int) -> Outcome:
        from drivers.perception.extrinsics import CameraExtrinsics, ExtrinsicsError

        done = tr.done("save", n)
        out = Outcome(self.name, n, started=tr.started("save", n))
        p = d / "camera-to-robot.json"
        try:
            ext = CameraExtrinsics.load(p)
        except ExtrinsicsError as e:
            if done:
                out.problems.append(f"{done} saves done, load: {e}")
            return out
        except Exception as e:  # noqa: BLE001
            out.problems.append(f"raw {type(e).__name__}: {e}")
            return out
        if ext.serial != str(done - 1):  # the last one saved whole, never a part of the next
            out.problems.append(f"version {ext.serial} after {done} saves")
        out.loaded = done  # the one being saved is the old file: nothing lost but it
        return out


# --------------------------------------------------------------------------- sweeping


def trace(workload: Workload, base: Path) -> Trace:
    d = base / f"{workload.name}-trace"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    tp = base / f"{workload.name}-trace.json"
    if run_child(workload, d, None, tp) is not None:
        raise RuntimeError(f"{workload.name}: the tracing child was killed")
    doc = json.loads(tp.read_text())
    tr = Trace(doc["bytes"], [tuple(m) for m in doc["marks"]])
    if isinstance(workload, SessionWorkload):
        tr.chunks = workload.chunks(d)  # type: ignore[attr-defined]
        tr.header_end = _mcap_header_end(d / "session.mcap")  # type: ignore[attr-defined]
    return tr


def _mcap_header_end(p: Path) -> int:
    """Where the session's metadata record (its manifest) ends: before it, not a session."""
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    bio = io.BytesIO(p.read_bytes())
    for rec in StreamReader(bio, emit_chunks=True).records:
        if isinstance(rec, Metadata):
            return bio.tell()
    raise RuntimeError(f"{p}: no metadata")


def crash_points(total: int, count: int | None, seed: int = 0) -> list[int]:
    """Byte offsets to kill at: every one of 0..total-1 (``count`` None), or ``count`` of them
    drawn without replacement (seeded), sorted."""
    if count is None or count >= total:
        return list(range(total))
    rng = np.random.default_rng(seed)
    return sorted(int(v) for v in rng.choice(total, size=count, replace=False))


def sweep(workload: Workload, base: Path, count: int | None = None,
          seed: int = 0) -> list[Outcome]:
    """Kill ``workload`` at each crash point and check what it left."""
    tr = trace(workload, base)
    outs = []
    for n in crash_points(tr.bytes, count, seed):
        d = base / f"{workload.name}-{n}"
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
        sig = run_child(workload, d, n)
        o = workload.check(d, tr, n)
        if sig != signal.SIGKILL:
            o.problems.append(f"the child was not killed at byte {n} (of {tr.bytes})")
        outs.append(o)
        shutil.rmtree(d, ignore_errors=True)
    return outs


def default_workloads(base: Path):
    """The four workloads, for the tests and the benchmark."""
    from runtime.config import load_scenario, scenario_path

    cell = base / "cell.toml"
    if not cell.exists():
        shutil.copyfile(scenario_path("paper-real"), cell)
    return [DatasetWorkload(cell=cell), SessionWorkload(), RegistryWorkload(
        load_scenario("paper-real"), base / "registry-src"), CalibrationWorkload()]


def replay_errors(log: list[dict]) -> list[str]:
    """What of a registry's log contradicts the state its own records replay to: a promotion
    that does not name the model it replaces, or promotes the current one; a rollback whose
    ``from`` is not the current model or whose ``model`` is not the one below it; an id added
    twice."""
    st: list[str] = []
    added: set[str] = set()
    bad = []
    for i, e in enumerate(log):
        top = st[-1] if st else None
        if e["event"] == "added":
            if e["model"] in added:
                bad.append(f"record {i}: {e['model']} added twice")
            added.add(e["model"])
        elif e["event"] == "promoted":
            if e.get("replaces") != top or e["model"] == top:
                bad.append(f"record {i}: promoted {e['model']} replacing "
                           f"{e.get('replaces')}, but {top} was current")
            st.append(e["model"])
        elif e["event"] == "rollback":
            if len(st) < 2 or e.get("from") != top or e["model"] != st[-2]:
                bad.append(f"record {i}: rollback from {e.get('from')} to {e['model']}, but the "
                           f"stack was {st}")
            if len(st) > 1:
                st.pop()
    return bad


# --------------------------------------------------------------------------- concurrency

CHILD = r"""
import random, sys, time
sys.path.insert(0, {root!r})
from runtime.learning.registry import Registry, RegistryError

root, seed, n, start = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
_stack = Registry.stack
def slow_stack(self, log=None):  # the review's widened window: the state read, then a pause
    st = _stack(self, log)
    time.sleep(0.002)
    return st
Registry.stack = slow_stack
reg = Registry(root)
rng = random.Random(seed)
import os
while not os.path.exists(start):  # both processes go at once
    time.sleep(0.001)
done = 0
for i in range(n):
    ids = reg.ids()
    try:
        if rng.random() < 0.5:
            reg.rollback(by=f"p{{seed}}")
        else:
            reg.promote(rng.choice(ids), by=f"p{{seed}}")
        done += 1
    except RegistryError:
        pass
print(done)
"""


def run_concurrent_registry_ops(root: Path, n_each: int, seeds=(1, 2)) -> int:
    """Two processes promote and roll back at random on one registry at once (seeded), the
    window between reading the state and writing the change widened as the review did;
    returns the operations they did."""
    start = root.parent / "start"
    start.unlink(missing_ok=True)
    code = CHILD.format(root=str(Path(__file__).resolve().parents[2]))
    procs = [subprocess.Popen([sys.executable, "-c", code, str(root), str(s), str(n_each),
                               str(start)], stdout=subprocess.PIPE, text=True)
             for s in seeds]
    start.write_text("go")
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    return sum(int(o.strip()) for o in outs)
