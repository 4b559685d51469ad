"""The exceptions of the session format (nothing here imports ``runtime``)."""

from __future__ import annotations

from pathlib import Path


class RecordedError(RuntimeError):
    """Replays an exception other than a device error that a recorded call raised."""


class StreamError(ValueError):
    """A session that cannot be read: names the file, where in it (``line``: the call's number
    in the recording, 0 for the file itself) and the field."""

    def __init__(self, path: Path | str, line: int, field: str, message: str) -> None:
        where = f"call {line}: " if line > 0 else ""
        super().__init__(f"{path}: {where}{field}: {message}")
        self.path, self.line, self.field = Path(path), line, field


class StreamDivergence(RuntimeError):
    """The replayed controller made another call than the recorded one."""


class StreamEnd(RuntimeError):
    """The recording has no more calls: the replay is over."""
