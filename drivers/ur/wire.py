"""Small, bounded Python clients for a UR controller: an RTDE liveness probe and the dashboard.

Why they exist: ur_rtde's constructors run with the GIL held and some of its calls have no
timeout (a server that accepts but never answers blocks them forever, freezing every Python
thread). So before the driver constructs or reconnects a ur_rtde interface it asks, with
plain sockets and a timeout on every step: does the controller accept a connection on 30004,
answer the RTDE handshake, and actually stream data? And it reads the dashboard (29999) for
remote control, safety status and robot mode, to turn them into clear errors.
"""

from __future__ import annotations

import enum
import socket
import struct
import time
from dataclasses import dataclass

RTDE_PORT = 30004
DASHBOARD_PORT = 29999

_V, _VERSION, _OUTPUTS, _START, _PAUSE, _DATA = 86, 118, 79, 83, 80, 85


class ProbeResult(enum.Enum):
    STREAMING = "streaming"  # handshake answered and data packages arrive
    UNREACHABLE = "unreachable"  # refused or no TCP connection within the timeout
    SILENT = "silent"  # connects but does not answer, or answers and sends no data
    PROTOCOL_ERROR = "protocol_error"


@dataclass(frozen=True)
class Probe:
    result: ProbeResult
    detail: str = ""
    version: tuple[int, int, int, int] | None = None
    duration_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.result is ProbeResult.STREAMING


def _recv_exact(sock: socket.socket, n: int, deadline: float) -> bytes:
    buf = b""
    while len(buf) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("timed out")
        sock.settimeout(left)
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("connection closed by the controller")
        buf += chunk
    return buf


def _recv_msg(sock: socket.socket, deadline: float) -> tuple[int, bytes]:
    size, mtype = struct.unpack(">HB", _recv_exact(sock, 3, deadline))
    if size < 3:
        raise ValueError(f"bad RTDE message size {size}")
    return mtype, _recv_exact(sock, size - 3, deadline)


def _send_msg(sock: socket.socket, mtype: int, payload: bytes = b"") -> None:
    sock.sendall(struct.pack(">HB", 3 + len(payload), mtype) + payload)


def probe_rtde(host: str, timeout_s: float = 1.0, port: int = RTDE_PORT) -> Probe:
    """Connect, negotiate protocol 2, set up a ``timestamp`` recipe, start, and wait for one
    data package, all within ``timeout_s``. Never blocks longer."""
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    try:
        sock = socket.create_connection((host, port), timeout=max(0.05, timeout_s))
    except OSError as e:
        return Probe(ProbeResult.UNREACHABLE, f"{host}:{port}: {e.strerror or e}",
                     duration_s=time.monotonic() - t0)
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        step = "protocol version"
        _send_msg(sock, _V, struct.pack(">H", 2))
        mtype, body = _recv_msg(sock, deadline)
        if mtype != _V or not body or body[0] != 1:
            return Probe(ProbeResult.PROTOCOL_ERROR, "the controller refused RTDE protocol 2",
                         duration_s=time.monotonic() - t0)
        step = "controller version"
        _send_msg(sock, _VERSION)
        mtype, body = _recv_msg(sock, deadline)
        version = struct.unpack(">IIII", body[:16]) if mtype == _VERSION and len(body) >= 16 \
            else None
        step = "output setup"
        _send_msg(sock, _OUTPUTS, struct.pack(">d", 125.0) + b"timestamp")
        mtype, body = _recv_msg(sock, deadline)
        if mtype != _OUTPUTS or not body or body[0] == 0:
            return Probe(ProbeResult.PROTOCOL_ERROR, "the controller refused a 'timestamp' "
                         "output recipe", version, time.monotonic() - t0)
        step = "start"
        _send_msg(sock, _START)
        step = "first data package"
        while True:
            mtype, body = _recv_msg(sock, deadline)
            if mtype == _DATA:
                break
        try:
            sock.settimeout(0.05)
            _send_msg(sock, _PAUSE)
        except OSError:
            pass
        return Probe(ProbeResult.STREAMING, "", version, time.monotonic() - t0)
    except TimeoutError:
        return Probe(ProbeResult.SILENT, f"{host}:{port} accepts connections but sent nothing "
                     f"within {timeout_s:g} s (waiting for: {step})",
                     duration_s=time.monotonic() - t0)
    except (OSError, ValueError, struct.error) as e:
        return Probe(ProbeResult.UNREACHABLE, f"{host}:{port}: {step}: {e}",
                     duration_s=time.monotonic() - t0)
    finally:
        sock.close()


class DashboardError(ConnectionError):
    pass


class Dashboard:
    """A line-based dashboard-server client with a timeout on every call (not thread-safe;
    one user at a time)."""

    def __init__(self, host: str, port: int = DASHBOARD_PORT, timeout_s: float = 2.0) -> None:
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""
        self.welcome = ""

    def connect(self) -> Dashboard:
        try:
            self._sock = socket.create_connection((self.host, self.port), self.timeout_s)
            self._sock.settimeout(self.timeout_s)
            self.welcome = self._readline()
        except OSError as e:
            self.close()
            raise DashboardError(f"dashboard server {self.host}:{self.port}: "
                                 f"{e.strerror or e}") from None
        return self

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def _readline(self) -> str:
        assert self._sock is not None
        while b"\n" not in self._buf:
            chunk = self._sock.recv(4096)
            if not chunk:
                raise ConnectionError("connection closed")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        return line.decode("utf-8", "replace").strip()

    def command(self, text: str) -> str:
        if self._sock is None:
            self.connect()
        try:
            assert self._sock is not None
            self._sock.sendall((text + "\n").encode())
            return self._readline()
        except OSError as e:
            self.close()
            raise DashboardError(f"dashboard server {self.host}:{self.port}: {text!r}: "
                                 f"{e.strerror or e}") from None

    def __enter__(self) -> Dashboard:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class ControllerReport:
    """What the dashboard says about the controller, parsed."""

    polyscope_version: tuple[int, ...]
    remote_control: bool | None  # None: not reported (PolyScope < 5.6)
    safety_status: str  # NORMAL, PROTECTIVE_STOP, ROBOT_EMERGENCY_STOP, ...
    robot_mode: str  # RUNNING, POWER_OFF, IDLE, ...
    program_state: str  # "PLAYING name", "STOPPED <unnamed>", ...


def _after_colon(text: str) -> str:
    return text.split(":", 1)[1].strip() if ":" in text else text.strip()


def read_controller_report(host: str, timeout_s: float = 2.0,
                           port: int = DASHBOARD_PORT) -> ControllerReport:
    """Ask the dashboard for version, remote control, safety status, robot mode and program
    state. Raises DashboardError when it cannot be reached."""
    with Dashboard(host, port, timeout_s) as db:
        ver_text = db.command("PolyscopeVersion")
        digits = []
        for tok in ver_text.replace("-", " ").split():
            parts = tok.split(".")
            if len(parts) >= 2 and all(p.isdigit() for p in parts):
                digits = [int(p) for p in parts]
                break
        version = tuple(digits) if digits else (0,)
        remote: bool | None = None
        if version[:1] == (5,) and len(version) > 1 and version[1] >= 6:
            remote = "true" in db.command("is in remote control").lower()
        safety = _after_colon(db.command("safetystatus")).upper()
        mode = _after_colon(db.command("robotmode")).upper()
        program = db.command("programState")
    return ControllerReport(version, remote, safety, mode, program)
