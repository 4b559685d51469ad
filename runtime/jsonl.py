"""Reading an append-only JSON-lines file (events, the model registry's log): one JSON value a
line, flushed line by line, so a crash can cut only the last line."""

from __future__ import annotations

import json
from pathlib import Path


class InvalidLine(ValueError):
    """A line before the last one is not JSON: the file is damaged, not cut."""

    def __init__(self, line_no: int) -> None:
        super().__init__(f"line {line_no}: invalid JSON")
        self.line_no = line_no


def read_jsonl(path: str | Path) -> tuple[list, int | None]:
    """The values of the file's lines (blank lines passed over), and the number of a cut last
    line that was dropped (None when the file ends cleanly); :class:`InvalidLine` for an
    invalid line before the last."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if i == last:
                return out, i + 1
            raise InvalidLine(i + 1) from None
    return out, None
