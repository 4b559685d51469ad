"""Reading an append-only JSON-lines file (events, the model registry's log): one JSON value a
line, flushed line by line, so a crash can cut only the last line; and a whole JSON file
(:func:`read_json`: every failure the caller's error, naming the file and where)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any


class InvalidLine(ValueError):
    """A line before the last one is not JSON: the file is damaged, not cut."""

    def __init__(self, line_no: int) -> None:
        super().__init__(f"line {line_no}: invalid JSON")
        self.line_no = line_no


def read_jsonl(path: str | Path) -> tuple[list, int | None]:
    """The values of the file's lines (blank lines passed over), and the number of a cut last
    line that was dropped (None when the file ends cleanly); :class:`InvalidLine` for an
    invalid line before the last (a line that is not UTF-8 is invalid)."""
    lines = Path(path).read_bytes().split(b"\n")
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line.decode("utf-8")))
        except (ValueError, RecursionError):  # not JSON, not UTF-8, nested beyond reason
            if i == last:
                return out, i + 1
            raise InvalidLine(i + 1) from None
    return out, None


def read_json(path: str | Path, error: Callable[[str, str, str], Exception]) -> Any:
    """The JSON value of a whole file. Anything wrong raises ``error(path, where, message)``
    (the caller's exception class): a missing or unreadable file ``(file)``, bytes that are not
    UTF-8 ``(file)``, invalid JSON ``line N``."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise error(str(p), "(file)", "missing") from None
    except OSError as e:
        raise error(str(p), "(file)", f"cannot read: {e.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise error(str(p), "(file)", f"not UTF-8 text: byte 0x{raw[e.start]:02x} on line "
                    f"{line}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(str(p), f"line {e.lineno}", f"invalid JSON: {e.msg}") from None
    except RecursionError:
        raise error(str(p), "(root)", "invalid JSON: nested too deeply") from None
