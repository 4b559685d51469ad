"""Reading a TOML file with errors that name the file: the cell and station files
(runtime/config.py, runtime/controller/settings.py) and the calibration file
(calibration/config.py) share it. At the bottom of the layers, so that every package can."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any


def read_toml(path: str | Path, error: Callable[[str, str, str], Exception]) -> dict[str, Any]:
    """Read and parse a TOML file. A missing or unreadable file raises
    ``error(path, "(file)", ...)``, a syntax error ``error(path, "(syntax)", ...)``; ``error``
    is the caller's exception class, called as ``(source, key, message)``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(str(path), "(file)", "no such file") from None
    except OSError as e:
        raise error(str(path), "(file)", f"cannot read: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise error(str(path), "(file)", f"not UTF-8 text: byte 0x{e.object[e.start]:02x} at "
                    f"offset {e.start} ({_line_col(e.object, e.start)})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(str(path), "(syntax)", str(e)) from None


def _line_col(raw: bytes, offset: int) -> str:
    nl = b"\n"
    return f"line {raw.count(nl, 0, offset) + 1}, column {offset - raw.rfind(nl, 0, offset)}"
