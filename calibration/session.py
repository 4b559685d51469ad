"""A calibration session on disk: every image and robot pose, append-only.

Layout of a session directory::

    SESSION_DIR/
      manifest.jsonl        one JSON record per line, appended and fsync'ed as samples arrive
      images/000001.png     lossless images, written to a temporary name and renamed
      solutions/<time>.json every solve of the session (never overwritten)
      camera_to_robot.json  the newest result file (drivers.perception.extrinsics format)

Records (``"type"`` field):

- ``session`` (first line): ``format`` = ``"hrc-cell/calibration-session"``, ``version`` 1,
  ``created``, ``setup`` (``eye-to-hand`` / ``eye-in-hand``), ``board`` (see
  :class:`calibration.board.BoardSpec`), ``camera`` {``serial``, ``intrinsics``}, ``mode``
  (``auto`` / ``manual``) and free-form ``robot`` / ``plan`` descriptions;
- ``pose``: ``id``, ``role`` (``calib`` or ``holdout``), ``tcp_pose`` [x, y, z, rx, ry, rz]
  (metres, axis-angle radians, as the robot reported it), ``q_rad`` (or null), ``t_s``;
- ``image``: ``id``, ``file`` (relative path), ``sha256``, ``width``, ``height``, ``t_s``;
- ``skip``: ``id``, ``reason`` (a planned pose that gave no sample: motion failed, robot moved
  during the capture...);
- ``detection``: ``id`` and what the live detection saw (informational: a solve detects again);
- ``note``: ``text``.

A sample is the pose and the image with the same ``id``: a missing or failed image can never
shift the pairing. Appending to an existing session (``--resume``) continues the ids. A crash can
at worst leave an incomplete last line, which reading reports and skips; an incomplete image
is never referenced (the record is written after the file is complete).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from calibration.board import BoardError, BoardSpec
from calibration.camera import CameraModelError, intrinsics_from_dict
from drivers.durable import json_object_line, set_aside_partial_tail
from drivers.perception.extrinsics import SETUPS, CameraIntrinsics

FORMAT = "hrc-cell/calibration-session"
VERSION = 1
MANIFEST = "manifest.jsonl"
ROLES = ("calib", "holdout")


class SessionError(ValueError):
    """A bad or unreadable session; names the file (and line and field)."""


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


@dataclass
class PoseRecord:
    id: int
    tcp_pose: np.ndarray
    role: str = "calib"
    q_rad: np.ndarray | None = None
    t_s: float = 0.0


@dataclass
class ImageRecord:
    id: int
    file: str
    sha256: str
    t_s: float = 0.0


@dataclass
class SessionData:
    """What a manifest says, checked."""

    path: Path
    header: dict[str, Any]
    setup: str
    board: BoardSpec
    serial: str
    intrinsics: CameraIntrinsics
    poses: dict[int, PoseRecord] = field(default_factory=dict)
    images: dict[int, ImageRecord] = field(default_factory=dict)
    skips: dict[int, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def max_id(self) -> int:
        ids = set(self.poses) | set(self.images) | set(self.skips)
        return max(ids) if ids else 0


class Session:
    """Writer of a session directory (see the module docstring)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._f = None
        self._next_id = 1

    # ---------------------------------------------------------------- open/create

    @classmethod
    def create(cls, path: str | os.PathLike[str], setup: str, board: BoardSpec, serial: str,
               intrinsics: CameraIntrinsics, mode: str = "auto",
               extra: dict[str, Any] | None = None) -> Session:
        path = Path(path)
        if (path / MANIFEST).exists():
            raise SessionError(f"{path / MANIFEST}: a session already exists here; use "
                               "--resume to add samples to it or choose another directory")
        (path / "images").mkdir(parents=True, exist_ok=True)
        s = cls(path)
        header = {"type": "session", "format": FORMAT, "version": VERSION, "created": now_iso(),
                  "setup": setup, "board": board.to_dict(),
                  "camera": {"serial": serial, "intrinsics": intrinsics.to_dict()},
                  "mode": mode}
        header.update(extra or {})
        s._open()
        s.append(header)
        return s

    @classmethod
    def resume(cls, path: str | os.PathLike[str]) -> tuple[Session, SessionData]:
        data = load_session(path)
        s = cls(Path(path))
        s._next_id = data.max_id + 1
        s._open()
        s.append({"type": "note", "text": f"resumed at {now_iso()}"})
        return s, data

    def _open(self) -> None:
        mf = self.path / MANIFEST
        if mf.exists():  # a line cut by a crash: set aside (a .partial file), not glued onto
            set_aside_partial_tail(mf, json_object_line)
        self._f = open(mf, "a", encoding="utf-8")  # noqa: SIM115

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---------------------------------------------------------------- writing

    def new_id(self) -> int:
        i = self._next_id
        self._next_id += 1
        return i

    def append(self, record: dict[str, Any]) -> None:
        """Append one record and flush it to disk."""
        if self._f is None:
            raise SessionError(f"{self.path / MANIFEST}: session is closed")
        self._f.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def add_pose(self, sample_id: int, tcp_pose: np.ndarray, role: str, t_s: float,
                 q_rad: np.ndarray | None = None) -> None:
        q = None if q_rad is None or not np.all(np.isfinite(q_rad)) else \
            [float(v) for v in q_rad]
        self.append({"type": "pose", "id": sample_id, "role": role,
                     "tcp_pose": [float(v) for v in tcp_pose], "q_rad": q, "t_s": float(t_s)})

    def add_image(self, sample_id: int, image: np.ndarray, t_s: float) -> str:
        """Write the image losslessly (temporary file + rename), then its record."""
        rel = f"images/{sample_id:06d}.png"
        target = self.path / rel
        if target.exists():
            raise SessionError(f"{target}: exists already (ids must not be reused)")
        ok, buf = cv2.imencode(".png", image)
        if not ok:
            raise SessionError(f"{target}: could not encode the image")
        data = buf.tobytes()
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".png", dir=target.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
        self.append({"type": "image", "id": sample_id, "file": rel,
                     "sha256": hashlib.sha256(data).hexdigest(), "width": int(image.shape[1]),
                     "height": int(image.shape[0]), "t_s": float(t_s)})
        return rel

    def skip(self, sample_id: int, reason: str) -> None:
        self.append({"type": "skip", "id": sample_id, "reason": reason})

    def note(self, text: str) -> None:
        self.append({"type": "note", "text": text})


# --------------------------------------------------------------------------- reading


def _fail(src: str, line: int, key: str, msg: str) -> SessionError:
    return SessionError(f"{src}:{line}: {key}: {msg}")


def _int_id(src: str, ln: int, rec: dict[str, Any]) -> int:
    v = rec.get("id")
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise _fail(src, ln, "id", f"expected a non-negative integer, got {v!r}")
    return v


def _floats(src: str, ln: int, rec: dict[str, Any], key: str, n: int,
            optional: bool = False) -> np.ndarray | None:
    v = rec.get(key)
    if v is None and optional:
        return None
    if not isinstance(v, list) or len(v) != n or any(
            isinstance(x, bool) or not isinstance(x, int | float) for x in v):
        raise _fail(src, ln, key, f"expected {n} numbers, got {v!r}")
    arr = np.array(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise _fail(src, ln, key, "expected finite numbers")
    return arr


def load_session(path: str | os.PathLike[str]) -> SessionData:
    """Read and check a session's manifest (does not read the images)."""
    path = Path(path)
    mf = path / MANIFEST
    src = str(mf)
    try:
        lines = mf.read_text(encoding="utf-8").split("\n")
    except FileNotFoundError:
        raise SessionError(f"{src}: no such file (is {path} a calibration session "
                           "directory?)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SessionError(f"{src}: cannot read: {e}") from None
    if lines and lines[-1] == "":
        lines.pop()
    records: list[tuple[int, dict[str, Any]]] = []
    warnings: list[str] = []
    for ln, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        try:
            rec = json.loads(text)
        except json.JSONDecodeError as e:
            if ln == len(lines):
                warnings.append(f"{src}:{ln}: incomplete last line ignored (interrupted "
                                "write)")
                continue
            raise _fail(src, ln, "(json)", f"not valid JSON: {e.msg}") from None
        if not isinstance(rec, dict) or not isinstance(rec.get("type"), str):
            raise _fail(src, ln, "type", "expected an object with a string \"type\"")
        records.append((ln, rec))
    if not records or records[0][1]["type"] != "session":
        raise _fail(src, 1, "type", "the first record must be the \"session\" header")
    ln, h = records[0]
    if h.get("format") != FORMAT:
        raise _fail(src, ln, "format", f"expected {FORMAT!r}, got {h.get('format')!r}")
    if h.get("version") != VERSION:
        raise _fail(src, ln, "version", f"unsupported version {h.get('version')!r}")
    setup = h.get("setup")
    if setup not in SETUPS:
        raise _fail(src, ln, "setup", f"expected one of {list(SETUPS)}, got {setup!r}")
    try:
        board = BoardSpec.from_dict(h.get("board"), f"{src}:{ln}")
    except BoardError as e:
        raise SessionError(str(e)) from None
    cam = h.get("camera")
    if not isinstance(cam, dict):
        raise _fail(src, ln, "camera", "expected an object with serial and intrinsics")
    serial = cam.get("serial", "")
    if not isinstance(serial, str):
        raise _fail(src, ln, "camera.serial", f"expected a string, got {serial!r}")
    try:
        intr = intrinsics_from_dict(cam.get("intrinsics"), f"{src}:{ln}")
    except CameraModelError as e:
        raise SessionError(str(e)) from None
    data = SessionData(path, h, setup, board, serial, intr, warnings=warnings)
    for ln, rec in records[1:]:
        kind = rec["type"]
        if kind == "pose":
            sid = _int_id(src, ln, rec)
            role = rec.get("role", "calib")
            if role not in ROLES:
                raise _fail(src, ln, "role", f"expected one of {list(ROLES)}, got {role!r}")
            if sid in data.poses:
                raise _fail(src, ln, "id", f"a second pose for sample {sid}")
            t = rec.get("t_s", 0.0)
            data.poses[sid] = PoseRecord(sid, _floats(src, ln, rec, "tcp_pose", 6), role,
                                         _floats(src, ln, rec, "q_rad", 6, optional=True),
                                         float(t) if isinstance(t, int | float) else 0.0)
        elif kind == "image":
            sid = _int_id(src, ln, rec)
            f = rec.get("file")
            if not isinstance(f, str) or not f or os.path.isabs(f) or ".." in Path(f).parts:
                raise _fail(src, ln, "file", f"expected a relative path in the session, got "
                            f"{f!r}")
            if sid in data.images:
                raise _fail(src, ln, "id", f"a second image for sample {sid}")
            sha = rec.get("sha256", "")
            data.images[sid] = ImageRecord(sid, f, sha if isinstance(sha, str) else "",
                                           float(rec.get("t_s", 0.0) or 0.0))
        elif kind == "skip":
            sid = _int_id(src, ln, rec)
            data.skips[sid] = str(rec.get("reason", ""))
        elif kind in ("detection", "note", "end", "session"):
            if kind == "session":
                raise _fail(src, ln, "type", "a second session header")
        else:
            raise _fail(src, ln, "type", f"unknown record type {kind!r}")
    return data


def read_image(data: SessionData, rec: ImageRecord) -> np.ndarray:
    """Load one image of a session, checking it is the file that was recorded."""
    p = data.path / rec.file
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise SessionError(f"{p}: image of sample {rec.id} is missing") from None
    if rec.sha256 and hashlib.sha256(raw).hexdigest() != rec.sha256:
        raise SessionError(f"{p}: image of sample {rec.id} does not match the sha256 "
                           "recorded in the manifest (changed after recording?)")
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SessionError(f"{p}: not a readable image")
    return img
