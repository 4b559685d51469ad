"""Version-2 JSON-lines stream recordings (``streams.jsonl``, before sessions were MCAP files),
converted into a session file: the same calls in the same order, the same results; the old
``meta`` becomes the manifest (with ``converted_from``). Version 1 recordings (before decisions
were recorded) cannot be replayed and are refused by name. The derived channels (scene,
state, decisions) are not made up: a converted session has the calls only. Nothing here
imports ``runtime``.
"""

from __future__ import annotations

import json
from pathlib import Path

from drivers.streams.codec import CALLS
from drivers.streams.errors import StreamError
from drivers.streams.mcapfile import FILE
from drivers.streams.replay import LEGACY_FILE

LEGACY_FORMAT = "hrc-cell-streams"


def convert(directory: str | Path) -> tuple[Path, int]:
    """Write ``DIR/session.mcap`` from ``DIR/streams.jsonl``; returns (its path, the number of
    calls). A cut last line is left out, as the old reader did."""
    from drivers.streams.writer import StreamWriter

    d = Path(directory)
    src = d / LEGACY_FILE
    if not src.is_file():
        raise StreamError(src, 0, "(file)", "missing: no JSON-lines recording to convert")
    lines = src.read_bytes().split(b"\n")
    lines = lines[:-1]  # the part after the last newline: empty, or cut while written
    if not lines:
        raise StreamError(src, 0, "(header)", "empty file")
    try:
        head = json.loads(lines[0])
    except ValueError as e:
        raise StreamError(src, 0, "line 1", f"not JSON: {e}") from None
    if not isinstance(head, dict) or head.get("format") != LEGACY_FORMAT:
        raise StreamError(src, 0, "line 1: format", f"expected {LEGACY_FORMAT!r}")
    if head.get("version") == 1:
        raise StreamError(src, 0, "line 1: version", "version 1, recorded before scheduling "
                          "decisions were: it cannot be converted; record the session again")
    if head.get("version") != 2:
        raise StreamError(src, 0, "line 1: version", f"unsupported version "
                          f"{head.get('version')!r} (converts version 2)")
    meta = dict(head.get("meta") or {}, converted_from=str(src))
    records = []
    for n, line in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(line)
        except ValueError as e:
            raise StreamError(src, 0, f"line {n}", f"not JSON: {e}") from None
        key = (rec.get("d"), rec.get("m")) if isinstance(rec, dict) else (None, None)
        if key not in CALLS:
            raise StreamError(src, 0, f"line {n}: d/m", f"unknown call {key[0]}.{key[1]}")
        records.append((key, {k: rec[k] for k in ("a", "r", "e") if k in rec}))
    w = StreamWriter(d, meta, views=False)
    try:
        for key, body in records:
            if key == ("clock", "now_s") and "r" in body:
                w._clock_s = float(body["r"])
            w._write(key[0], key[1], body)
    finally:
        w.close()
    return d / FILE, len(records)
