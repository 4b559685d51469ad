"""Writing files so that a crash or a power cut leaves them whole.

- :func:`replace_file`: a file replaced whole (a dataset's ``meta.json``, a registry's
  ``registry.json``, a model's ``model.json``, a calibration file) is written to a temporary
  file beside it, fsynced, and renamed over the old one (the directory fsynced too): a reader
  sees the old file or the new one, never a part of either, whenever the writer is killed.
- :class:`Syncer`: the recorders' schedule for a power cut. An append-only file written row by
  row and flushed (a process crash loses at most the row being written) is still in the OS's
  page cache until it is fsynced; the syncer's own thread fsyncs the files it was given every
  ``interval_s`` when something was written since, off the caller's (the tick's) path, and
  keeps the figures: how long each fsync took and the most data was ever at risk (the time
  from the oldest write not yet synced to the end of the fsync that made it durable).

Nothing here imports ``runtime`` (the calibration files are written from ``drivers``).
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path


def fsync_dir(directory: str | Path) -> None:
    """Make a rename or a new file in ``directory`` durable (a no-op where directories cannot
    be opened)."""
    try:
        fd = os.open(str(directory), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def replace_file(path: str | Path, data: bytes | str, *, mode: int | None = None) -> Path:
    """Write ``data`` (str: UTF-8) as the whole of ``path``: a temporary file in the same
    directory, fsynced, renamed over ``path``, the directory fsynced. ``mode``: the new file's
    permissions (default 0o644 less the umask, like ``open``)."""
    path = Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with open(tmp, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, (0o644 & ~umask) if mode is None else mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_dir(path.parent)
    return path


def json_object_line(fragment: bytes) -> bool:
    """Whether a line cut before its newline is nevertheless a whole JSON object (the crash
    came between its last byte and the newline): a reader keeps it, so the repair does too."""
    try:
        return isinstance(json.loads(fragment.decode("utf-8")), dict)
    except (ValueError, RecursionError):
        return False


def set_aside_partial_tail(path: str | Path,
                           whole: Callable[[bytes], bool] | None = None) -> bytes | None:
    """If an append-only file of lines ends in a partial line (a crash mid-write), move that
    fragment, byte for byte, to ``<stem>.partial`` beside it (``samples.partial``,
    ``events.partial``, ``log.partial``) and cut the file at its last complete line, so that
    new lines start on their own and the file stays valid; a cut first line (a header) is set
    aside the same way, leaving the file empty. A fragment ``whole`` accepts (a JSON line that
    lacks only its newline, :func:`json_object_line`) is ended with its newline instead.
    Returns the fragment set aside, or None."""
    path = Path(path)
    with open(path, "rb+") as r:
        r.seek(0, 2)
        size = r.tell()
        if size == 0:
            return None
        r.seek(max(0, size - 65536))
        tail = r.read()
        if tail.endswith(b"\n"):
            return None
        cut = tail.rfind(b"\n")
        keep = size - len(tail) + cut + 1 if cut >= 0 else 0
        if cut < 0 and size > len(tail):  # a "line" longer than 64 KiB: read all of it
            r.seek(0)
            tail = r.read()
            cut = tail.rfind(b"\n")
            keep = cut + 1
        fragment = tail[cut + 1:]
        if whole is not None and whole(fragment):
            r.seek(0, 2)
            r.write(b"\n")
            r.flush()
            os.fsync(r.fileno())
            return None
        with open(path.with_name(path.stem + ".partial"), "ab") as side:
            side.write(fragment + b"\n")
            side.flush()
            os.fsync(side.fileno())  # the fragment is kept before it is cut from the file
        r.truncate(keep)
        r.flush()
        os.fsync(r.fileno())
    return fragment


class Syncer:
    """fsyncs the files of a recorder on a schedule, on a thread of its own (module doc).

    ``interval_s``: at most this long between a write and the start of the fsync that makes it
    durable (so at most ``interval_s`` plus one fsync of data is at risk on a power cut; the
    writers use half the station's ``[recording] at_risk_s``). Call :meth:`wrote` after each
    write (cheap: a time stamp); :meth:`close` syncs what is left and stops the thread.
    ``fsync_s`` (the durations) and ``max_at_risk_s`` are the figures."""

    def __init__(self, interval_s: float, name: str = "syncer") -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s!r}")
        self.interval_s = float(interval_s)
        self._files: list = []
        self._dirty_since: float | None = None
        self._cond = threading.Condition()
        self._closed = False
        self.fsync_s: list[float] = []
        self.max_at_risk_s = 0.0
        self.syncs = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def add(self, f) -> None:
        """Sync file object (or descriptor) ``f`` too."""
        with self._cond:
            self._files.append(f)

    def wrote(self) -> None:
        if self._dirty_since is None:
            self._dirty_since = time.monotonic()

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._closed:
                    self._cond.wait(self.interval_s)
                closed = self._closed
            self.sync()
            if closed:
                return

    def sync(self) -> None:
        """fsync the files now if anything was written since the last sync."""
        since = self._dirty_since
        if since is None:
            return
        self._dirty_since = None  # a write from now on waits for the next sync
        t0 = time.monotonic()
        try:
            for f in list(self._files):
                fd = f if isinstance(f, int) else f.fileno()
                os.fsync(fd)
        except (OSError, ValueError) as e:  # a closed file, a full disk: said by the writer
            self.error = e
            return
        t1 = time.monotonic()
        self.fsync_s.append(t1 - t0)
        self.max_at_risk_s = max(self.max_at_risk_s, t1 - since)
        self.syncs += 1

    def close(self) -> None:
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        self._thread.join()
