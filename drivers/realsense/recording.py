"""Checks on a recording file before pyrealsense2 plays it, so a bad file gives a clear error.

pyrealsense2 2.59 writes ``.db3`` recordings (rosbag2: an SQLite database with ``topics`` and
``messages`` tables, one message per image) and plays those and ROS1 ``.bag`` files. Its own
errors for a damaged file range from an SQL message to *silently playing nothing*, so
:func:`inspect_recording` looks at the file first: it exists, has a known extension, is an
intact SQLite database with RealSense image topics (``.db3``) or starts with the ROS1 bag
magic (``.bag``), and, for ``.db3``, how many colour and depth frames it holds (playback
compares what it delivers with that count). Every error is a :class:`RecordingError` naming
the file.
"""

from __future__ import annotations

import os
import re
import sqlite3
from dataclasses import dataclass
from pathlib import Path

from drivers.realsense.base import RecordingError

BAG_MAGIC = b"#ROSBAG V2.0\n"
_FRAME_NUMBER = re.compile(rb"Frame number=(\d+)")


@dataclass(frozen=True)
class RecordingInfo:
    path: str
    kind: str  # "db3" or "bag"
    size_bytes: int
    n_color_frames: int | None  # None when unknown (.bag files are not indexed here)
    n_depth_frames: int | None
    topics: tuple[str, ...] = ()
    # frame number of the last colour frame (from the frames' metadata); None when unknown
    last_color_frame_number: int | None = None


def inspect_recording(path: str | os.PathLike[str], verify: bool = True) -> RecordingInfo:
    """Check ``path`` and describe it; raises :class:`RecordingError` naming the file."""
    p = Path(path)
    src = str(p)
    if not p.exists():
        raise RecordingError(f"{src}: recording not found (no such file)")
    if not p.is_file():
        raise RecordingError(f"{src}: not a file")
    size = p.stat().st_size
    ext = p.suffix.lower()
    if ext == ".bag":
        with open(p, "rb") as f:
            head = f.read(len(BAG_MAGIC))
        if head != BAG_MAGIC:
            raise RecordingError(
                f"{src}: not a ROS1 bag recording (the file does not start with "
                f"{BAG_MAGIC!r}; it is {size} bytes)"
            )
        return RecordingInfo(src, "bag", size, None, None)
    if ext != ".db3":
        raise RecordingError(f"{src}: unsupported recording type {ext!r} (expected .db3 or .bag)")
    if size == 0:
        raise RecordingError(f"{src}: empty file (0 bytes), not a recording")
    try:
        con = sqlite3.connect(f"file:{p.resolve()}?mode=ro", uri=True)
    except sqlite3.Error as e:
        raise RecordingError(f"{src}: cannot open as a .db3 recording (SQLite: {e})") from None
    try:
        if verify:
            res = con.execute("PRAGMA quick_check").fetchall()
            if [r[0] for r in res] != ["ok"]:
                first = str(res[0][0]).splitlines()
                detail = "; ".join(first[:2])
                raise RecordingError(
                    f"{src}: corrupt or truncated .db3 recording (SQLite integrity check: "
                    f"{detail})"
                )
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not {"topics", "messages"} <= tables:
            raise RecordingError(
                f"{src}: not a RealSense recording (no 'topics'/'messages' tables; has "
                f"{sorted(tables)})"
            )
        rows = con.execute(
            "SELECT topics.name, COUNT(messages.id) FROM topics LEFT JOIN messages "
            "ON messages.topic_id = topics.id GROUP BY topics.id"
        ).fetchall()
        last_fn = None
        for (blob,) in con.execute(
            "SELECT messages.data FROM messages JOIN topics ON messages.topic_id = topics.id "
            "WHERE topics.name LIKE '%/Color\\_%/image/metadata' ESCAPE '\\'"
        ):
            m = _FRAME_NUMBER.search(bytes(blob))
            if m:
                last_fn = max(last_fn or 0, int(m.group(1)))
    except sqlite3.DatabaseError as e:
        raise RecordingError(f"{src}: corrupt or truncated .db3 recording (SQLite: {e})") from None
    finally:
        con.close()
    topics = tuple(r[0] for r in rows)
    n_color = sum(n for name, n in rows if "/Color_" in name and "/image/data" in name)
    n_depth = sum(n for name, n in rows if "/Depth_" in name and "/image/data" in name)
    if n_color == 0:
        raise RecordingError(f"{src}: the recording has no colour frames")
    return RecordingInfo(src, "db3", size, n_color, n_depth, topics, last_fn)
