"""The session file: MCAP written with the ``mcap`` library (chunked, zstd), read back in
file order with whatever a crash left of it.

Layout of ``session.mcap``::

    Header                 library "hrc-cell"
    Metadata               "hrc-cell.session": {format, version, manifest (JSON)}
    Schema/Channel/Chunk*  one channel per recorded call kind, /calls/<device>.<method>
                           (JSON, jsonschema), and the derived channels /cell/scene
                           (foxglove.SceneUpdate, protobuf), /cell/state, /cell/decision,
                           /cell/model_check (JSON)
    DataEnd, summary, Footer   (written by a clean close only)

Every call message's ``sequence`` is its number in the session (1, 2, ...), which gives the
order of the calls across channels (within a chunk the messages are grouped by channel, which
compresses better); ``log_time`` is the session's start (epoch ns) plus the
cell clock's time since its first reading.

Writing happens on a thread of its own (:class:`SessionSink`): the tick only queues what it
recorded. A chunk is closed, compressed and written (and the file flushed) when it holds
``chunk_bytes`` or ``flush_s`` seconds have passed, so a crash loses at most the chunk being
filled; with ``sync_s`` (the station's ``[recording] at_risk_s / 2``) a chunk is closed at
least that often and fsynced on the writer's thread, so a power cut loses at most about
``2 * sync_s`` of the session (``max_at_risk_s`` says how much it was). :func:`read_session`
reads a file that has no summary (killed while recording) or ends in a partial chunk: it keeps
every complete chunk and reports what it set aside.
"""

from __future__ import annotations

import io
import json
import os
import queue
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mcap.writer as _mcap_writer
from mcap.exceptions import McapError
from mcap.records import Channel as McapChannel
from mcap.records import Chunk, Footer, Message, Metadata
from mcap.records import Schema as McapSchema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

from drivers.streams.errors import StreamError


class _ZstdOffTheGil:
    """What ``mcap.writer`` calls ``zstandard``: the same module, but ``compress`` runs on
    zstd's own worker thread (``threads=1``), without Python's GIL. The library's call,
    ``zstandard.compress``, holds the GIL for the whole chunk (~10 ms for 1 MB here), and a
    tick that wakes meanwhile waits for it (measured: p99 of a 2 ms sleep 19 ms against 0.6 ms
    this way). The output is a standard zstd frame (level 3, content size written)."""

    def __init__(self, module) -> None:
        self._module = module
        self._local = threading.local()  # a compressor is not shared between threads

    def compress(self, data: bytes) -> bytes:
        c = getattr(self._local, "c", None)
        if c is None:
            c = self._local.c = self._module.ZstdCompressor(level=3, threads=1)
        return c.compress(data)

    def __getattr__(self, name: str):
        return getattr(self._module, name)


if not isinstance(_mcap_writer.zstandard, _ZstdOffTheGil) and _mcap_writer.zstandard:
    _mcap_writer.zstandard = _ZstdOffTheGil(_mcap_writer.zstandard)

FORMAT = "hrc-cell-session"
VERSION = 3
FILE = "session.mcap"
META_NAME = "hrc-cell.session"
CALL_PREFIX = "/calls/"
LIBRARY = "hrc-cell"


@dataclass(frozen=True)
class ChannelSpec:
    """A channel's schema: name, encoding ('jsonschema', 'protobuf'), bytes; message
    encoding ('json', 'protobuf')."""

    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str


#: what the writer thread is handed: a ready message, or something it derives messages from
Derive = Callable[[Any, Callable[[float], int]], list[tuple[str, bytes, float]]]


class SessionSink:
    """Appends messages to a new MCAP file (an existing one is refused) on its own thread.

    ``specs``: topic -> :class:`ChannelSpec` (channels are registered at their first message).
    ``put`` queues a message (any thread); ``put_derived(fn, item)`` queues ``item`` for the
    thread to turn into messages with ``fn`` (the derived channels: the tick hands over a
    snapshot, the thread builds the scene). ``close`` writes the rest, the summary, and
    fsyncs."""

    def __init__(self, path: str | Path, manifest: dict, specs: dict[str, ChannelSpec], *,
                 start_ns: int | None = None, chunk_bytes: int = 1024 * 1024,
                 flush_s: float = 30.0, sync_s: float | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "xb")  # noqa: SIM115 (closed in close())
        # chunks are closed here (chunk_bytes, flush_s), not by the library; no message
        # indexes (16 uncompressed bytes per message, as much as the compressed data itself):
        # readers find the chunks by the chunk index of the summary, or in file order
        self._w = Writer(self._f, chunk_size=1 << 40, compression=CompressionType.ZSTD,
                         index_types=IndexType.CHUNK | IndexType.ATTACHMENT
                         | IndexType.METADATA)
        self._w.start(profile="", library=LIBRARY)
        self._w.add_metadata(META_NAME, {"format": FORMAT, "version": str(VERSION),
                                         "manifest": json.dumps(manifest)})
        self._f.flush()
        self.specs = dict(specs)
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self._t0: float | None = None
        self._last_ns = self.start_ns
        # sync_s: a power cut's bound: a chunk is closed, written and fsynced (on this thread,
        # off the tick) at least every sync_s while messages come
        self.sync_s = sync_s
        if sync_s is not None:
            flush_s = min(flush_s, sync_s)
        self.chunk_bytes, self.flush_s = chunk_bytes, flush_s
        self.fsync_s: list[float] = []  # each chunk's fsync
        self.max_at_risk_s = 0.0  # the longest a message waited to be on disk
        self._oldest: float | None = None  # when the oldest message not yet on disk came
        self._pending = 0
        self._buf: list[tuple[int, int, bytes, int]] = []  # the chunk being filled
        self._last_flush = time.monotonic()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.error: BaseException | None = None
        self.messages = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="session-writer", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ any thread
    def put(self, topic: str, data: Any, t_s: float | None, sequence: int = 0) -> None:
        """Queue one message: ``data`` bytes, or a JSON-ready object encoded on the thread."""
        if self.error is not None:
            raise StreamError(self.path, 0, "(writing)", f"the session file writer failed: "
                              f"{type(self.error).__name__}: {self.error}")
        self._q.put((topic, data, t_s, sequence))

    def put_many(self, items: list[tuple[str, Any, float | None, int]]) -> None:
        """Queue several messages (``put``'s arguments each) at once: one wake-up."""
        if self.error is not None:
            self.put("", b"", None)  # raises
        self._q.put(("", items, None, 0))

    def put_derived(self, fn: Derive, item: Any) -> None:
        self._q.put((None, fn, item, 0))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._thread.join()
        try:
            if self.error is None:
                self._flush()
                self._w.finish()
            self._f.flush()
            os.fsync(self._f.fileno())
        finally:
            self._f.close()
        if self.error is not None:
            raise StreamError(self.path, 0, "(writing)", f"the session file writer failed: "
                              f"{type(self.error).__name__}: {self.error}")

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=self.flush_s)
            except queue.Empty:
                item = ()
            try:
                if item is None:
                    return
                if item:
                    topic, data, t_s, seq = item
                    if topic == "":  # several
                        for tp, payload, ts, sq in data:
                            self._add(tp, payload, ts, sq)
                    elif topic is None:  # derived: data is the function, t_s the item
                        for tp, payload, ts in data(t_s, self.stamp_ns):
                            self._add(tp, payload, ts, 0)
                        time.sleep(0)  # hand the GIL to a waiting tick (else it waits 5 ms)
                    else:
                        self._add(topic, data, t_s, seq)
                if (self._pending >= self.chunk_bytes
                        or (self._pending and time.monotonic() - self._last_flush
                            >= self.flush_s)):
                    self._flush()
            except BaseException as e:  # a full disk...: said at the next put and at close
                self.error = e
                return

    def _flush(self) -> None:
        # a chunk's messages go in grouped by channel (compresses to about half of the
        # interleaved order); readers order them by log time, the replay by sequence
        buf, self._buf = self._buf, []
        for i, (cid, ns, data, seq) in enumerate(sorted(buf, key=lambda m: m[0])):
            self._w.add_message(cid, ns, data, ns, seq)
            if i % 128 == 127:
                time.sleep(0)  # let the tick thread have the GIL: it waits < a slice
        self._w.flush()  # closes the chunk, writes it, flushes the file
        if self.sync_s is not None:
            t0 = time.monotonic()
            os.fsync(self._f.fileno())
            t1 = time.monotonic()
            self.fsync_s.append(t1 - t0)
            if self._oldest is not None:
                self.max_at_risk_s = max(self.max_at_risk_s, t1 - self._oldest)
        self._oldest = None
        self._pending = 0
        self._last_flush = time.monotonic()

    def stamp_ns(self, t_s: float) -> int:
        """The log time of cell clock time ``t_s`` (the writer's thread only)."""
        if self._t0 is None:
            self._t0 = t_s
        return self.start_ns + round((t_s - self._t0) * 1e9)

    def _channel(self, topic: str) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None:
            spec = self.specs[topic]
            sid = self._schema_ids.get(spec.schema_name)
            if sid is None:
                sid = self._schema_ids[spec.schema_name] = self._w.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema_data)
            cid = self._channel_ids[topic] = self._w.register_channel(
                topic, spec.message_encoding, sid)
        return cid

    def _add(self, topic: str, data: Any, t_s: float | None, seq: int) -> None:
        if not isinstance(data, bytes | bytearray):
            data = json.dumps(data, separators=(",", ":")).encode()
        if t_s is not None:
            self._last_ns = max(self._last_ns, self.stamp_ns(t_s))
        self._buf.append((self._channel(topic), self._last_ns, bytes(data), seq))
        if self._oldest is None:
            self._oldest = time.monotonic()
        self._pending += len(data) + 31
        self.messages += 1


# --------------------------------------------------------------------------- reading


@dataclass
class SessionMessage:
    topic: str
    sequence: int
    log_time_ns: int
    data: bytes


@dataclass
class SessionContents:
    """What :func:`read_session` found: the manifest, the messages in file order (of the
    topics asked for), the channels, and what was set aside at a cut end."""

    path: Path
    manifest: dict
    messages: list[SessionMessage] = field(default_factory=list)
    topics: dict[str, ChannelSpec] = field(default_factory=dict)
    complete: bool = False  # the file was closed cleanly (footer present)
    partial_tail: str | None = None  # what was set aside, said in words
    size_bytes: int = 0


def resolve(path: str | Path) -> Path:
    """The session file of ``path`` (the file itself, or the directory holding it)."""
    p = Path(path)
    return p if p.suffix == ".mcap" or p.is_file() else p / FILE


def _check_header(path: Path, md: Metadata | None) -> dict:
    if md is None or md.name != META_NAME:
        raise StreamError(path, 0, "metadata", f"no {META_NAME!r} record at the start: not an "
                          "hrc-cell session file")
    d = md.metadata
    if d.get("format") != FORMAT:
        raise StreamError(path, 0, "metadata.format", f"expected {FORMAT!r}, got "
                          f"{d.get('format')!r}")
    if d.get("version") != str(VERSION):
        raise StreamError(path, 0, "metadata.version", f"version {d.get('version')!r}, written "
                          f"by an incompatible hrc-cell; this one reads version {VERSION}: "
                          "record the session again")
    try:
        manifest = json.loads(d.get("manifest", ""))
    except ValueError as e:
        raise StreamError(path, 0, "metadata.manifest", f"not JSON: {e}") from None
    if not isinstance(manifest, dict):
        raise StreamError(path, 0, "metadata.manifest", "expected an object")
    return manifest


def read_manifest(path: str | Path) -> dict:
    """The manifest of a session file, from its first records only."""
    p = resolve(path)
    if not p.is_file():
        raise StreamError(p, 0, "(file)", "missing: not a session recording")
    with open(p, "rb") as f:
        head = f.read(1 << 20)
    md = None
    try:
        for rec in StreamReader(io.BytesIO(head), emit_chunks=True).records:
            if isinstance(rec, Metadata):
                md = rec
                break
            if isinstance(rec, Chunk | McapChannel | McapSchema | Message):
                break
    except (McapError, EOFError, struct.error, ValueError) as e:
        if md is None:
            raise StreamError(p, 0, "(header)", f"not an MCAP file: {e}") from None
    return _check_header(p, md)


def read_session(path: str | Path, topics: Callable[[str], bool] | None = None
                 ) -> SessionContents:
    """Read a session file in file order, keeping the messages whose topic ``topics`` accepts
    (all by default). A file cut while it was written (no footer, a partial chunk) gives every
    complete chunk; ``partial_tail`` says what was set aside."""
    p = resolve(path)
    if not p.is_file():
        raise StreamError(p, 0, "(file)", "missing: not a session recording")
    raw = p.read_bytes()
    bio = io.BytesIO(raw)
    schemas: dict[int, McapSchema] = {}
    channels: dict[int, McapChannel] = {}
    out: SessionContents | None = None
    good = 0
    reader = StreamReader(bio, emit_chunks=True, validate_crcs=False)
    it: Iterator = iter(reader.records)

    def take(rec) -> None:
        if isinstance(rec, McapSchema):
            schemas[rec.id] = rec
        elif isinstance(rec, McapChannel):
            channels[rec.id] = rec
            s = schemas.get(rec.schema_id)
            out.topics[rec.topic] = ChannelSpec(
                "" if s is None else s.name, "" if s is None else s.encoding,
                b"" if s is None else s.data, rec.message_encoding)
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise ValueError(f"message on unknown channel {rec.channel_id}")
            if topics is None or topics(ch.topic):
                out.messages.append(SessionMessage(ch.topic, rec.sequence, rec.log_time,
                                                   rec.data))

    try:
        for rec in it:
            if out is None:
                if type(rec).__name__ == "Header":
                    good = bio.tell()
                    continue
                out = SessionContents(p, _check_header(p, rec if isinstance(rec, Metadata)
                                                       else None), size_bytes=len(raw))
                good = bio.tell()
                continue
            if isinstance(rec, Chunk):
                if rec.uncompressed_crc and zlib.crc32(_chunk_data(rec)) != rec.uncompressed_crc:
                    raise ValueError("chunk CRC mismatch")
                for r in breakup_chunk(rec):
                    take(r)
            elif isinstance(rec, Footer):
                out.complete = True
            else:
                take(rec)
            good = bio.tell()
    except StreamError:
        raise
    except Exception as e:  # a cut or damaged end: keep what came before
        if out is None:
            raise StreamError(p, 0, "(header)", f"not an MCAP session file: "
                              f"{type(e).__name__}: {e}") from None
        cut = len(raw) - good
        if cut > 0:
            what = type(e).__name__ + (f": {e}" if str(e) else "")
            out.partial_tail = (f"{cut} bytes after byte {good} set aside (cut while it was "
                                f"written: {what})")
    if out is None:
        raise StreamError(p, 0, "(header)", "empty: not an MCAP session file")
    return out


def _chunk_data(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(chunk.data,
                                                       max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    return chunk.data
