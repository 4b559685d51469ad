"""The UR controller emulator's network side: one thread, one ``select`` loop, real time.

Listens on one loopback address (any 127.x.y.z, so several emulators run side by side; the
RTDE port 30004 is fixed in ur_rtde):

- 30004 RTDE v2: protocol version, controller version, output recipes (with the frequency of
  each), input recipes (ids handed out 1, 2, 3... per connection; a field another connection
  already writes answers IN_USE, an unknown one NOT_FOUND), start, pause, data packages both
  ways. Outputs go out every control cycle (500 Hz for controller major version > 3, else 125).
- 29999 dashboard: the subset ur_rtde and an operator use (version, serial number, remote
  control, robot/safety mode, program state, play/pause/stop, unlock protective stop, power on,
  brake release, close popups...).
- 30003 script sink: programs sent by ur_rtde (its control script is recognised and emulated).
- the control channel (default port 30100): JSON lines for tests, benchmarks and the lead's
  tools: status, the stream history, the motion log, the human position, digital inputs and
  the pendant's speed slider, and fault injection (protective stop and release, emergency stop,
  power on, connection drop, frozen stream, frozen new connections, program stopped, a
  rejected variable, local control, refused scripts).

Each control cycle: inputs received so far are applied, the program steps, the world steps,
and every started output recipe is packed and sent. When the process falls behind it runs the
missed cycles (the world never skips time) and sends only the newest state, as ur_rtde keeps
only the newest package anyway. Everything is single-threaded: no locks.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import selectors
import socket
import struct
import time
from collections.abc import Callable

from sim_backends.ur_emulator import protocol as P
from sim_backends.ur_emulator.controller import Controller

log = logging.getLogger("hrc.ur_emulator")

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003
CONTROL_PORT = 30100
MAX_OUT_BUFFER = 256 * 1024  # data packages are dropped for a client that does not read
MAX_CATCH_UP_S = 0.25

_U16 = struct.Struct(">H")
_D = struct.Struct(">d")

HISTORY_FIELDS = ("timestamp", "sent_monotonic_s", "actual_q", "actual_TCP_pose",
                  "speed_scaling", "target_speed_fraction", "robot_mode", "safety_mode",
                  "safety_status_bits", "robot_status_bits", "runtime_state",
                  "actual_digital_input_bits")


class _Conn:
    kind = "conn"

    def __init__(self, server: EmulatorServer, sock: socket.socket, peer) -> None:
        self.server = server
        self.sock = sock
        self.peer = peer
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.closed = False

    def queue(self, data: bytes, droppable: bool = False) -> bool:
        if self.closed:
            return False
        if droppable and len(self.outbuf) > MAX_OUT_BUFFER:
            return False
        self.outbuf += data
        self.flush()
        return True

    def flush(self) -> None:
        if not self.outbuf or self.closed:
            return
        try:
            n = self.sock.send(self.outbuf)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self.server.close_conn(self)
            return
        del self.outbuf[:n]
        self.server.want_write(self, bool(self.outbuf))

    def on_data(self, data: bytes) -> None:
        raise NotImplementedError


class _RecipeOut:
    __slots__ = ("recipe", "period")

    def __init__(self, recipe: P.Recipe, period: int) -> None:
        self.recipe = recipe
        self.period = period


class RTDESession(_Conn):
    kind = "rtde"

    def __init__(self, *a) -> None:
        super().__init__(*a)
        self.protocol_version = 1
        self.outputs: dict[int, _RecipeOut] = {}
        self.inputs: dict[int, P.Recipe] = {}
        self.started = False
        self.claimed: set[str] = set()
        self.packages_in = 0
        self.frozen = False  # this connection gets no data packages (fault injection)

    def on_data(self, data: bytes) -> None:
        self.inbuf += data
        while len(self.inbuf) >= 3:
            size, mtype = P.HEADER.unpack_from(self.inbuf, 0)
            if size < 3:
                log.warning("rtde %s: bad message size %d, closing", self.peer, size)
                self.server.close_conn(self)
                return
            if len(self.inbuf) < size:
                return
            payload = bytes(self.inbuf[3:size])
            del self.inbuf[:size]
            self.handle(mtype, payload)
            if self.closed:
                return

    def handle(self, mtype: int, payload: bytes) -> None:
        srv, ctl = self.server, self.server.ctl
        if mtype == P.DATA_PACKAGE:
            if not payload:
                return
            recipe = self.inputs.get(payload[0])
            if recipe is None:
                srv.note(f"rtde {self.peer}: data package for unknown input recipe {payload[0]}")
                return
            try:
                values = recipe.unpack(payload)
            except struct.error as e:
                srv.note(f"rtde {self.peer}: malformed data package for recipe "
                         f"{recipe.recipe_id}: {e}")
                return
            self.packages_in += 1
            ctl.apply_inputs(values)
        elif mtype == P.REQUEST_PROTOCOL_VERSION:
            version = _U16.unpack_from(payload, 0)[0] if len(payload) >= 2 else 0
            ok = version in (1, 2)
            if ok:
                self.protocol_version = version
            self.queue(P.pack_message(mtype, bytes([1 if ok else 0])))
        elif mtype == P.GET_URCONTROL_VERSION:
            self.queue(P.pack_message(mtype, struct.pack(">IIII", *ctl.settings.version)))
        elif mtype == P.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self.setup_outputs(payload)
        elif mtype == P.CONTROL_PACKAGE_SETUP_INPUTS:
            self.setup_inputs(payload)
        elif mtype == P.CONTROL_PACKAGE_START:
            ok = bool(self.outputs)
            self.started = ok
            self.queue(P.pack_message(mtype, bytes([1 if ok else 0])))
        elif mtype == P.CONTROL_PACKAGE_PAUSE:
            self.started = False
            self.queue(P.pack_message(mtype, bytes([1])))
        elif mtype == P.TEXT_MESSAGE:
            pass
        else:
            srv.note(f"rtde {self.peer}: unknown message type {mtype}")

    def setup_outputs(self, payload: bytes) -> None:
        srv, ctl = self.server, self.server.ctl
        if self.protocol_version >= 2:
            freq = _D.unpack_from(payload, 0)[0] if len(payload) >= 8 else srv.frequency_hz
            text = payload[8:].decode("ascii", "replace")
        else:
            freq, text = 125.0, payload.decode("ascii", "replace")
        names = tuple(n for n in text.split(",") if n)
        types = []
        for n in names:
            if (n in srv.rejected or n not in P.OUTPUT_TYPES
                    or not P.variable_available(n, ctl.settings.version)):
                types.append("NOT_FOUND")
            else:
                types.append(P.OUTPUT_TYPES[n])
        ok = bool(names) and "NOT_FOUND" not in types and math.isfinite(freq) and freq > 0
        rid = 0
        if ok:
            rid = len(self.outputs) + 1
            period = max(1, round(srv.frequency_hz / min(freq, srv.frequency_hz)))
            self.outputs[rid] = _RecipeOut(P.Recipe.build(rid, names, tuple(types)), period)
            if srv.freeze_new_except is not None and names != srv.freeze_new_except:
                self.frozen = True
        else:
            missing = [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"]
            srv.note(f"rtde {self.peer}: output setup refused, not found: {missing}")
        srv.note(f"rtde {self.peer}: setup outputs id={rid} f={freq:g} ({len(names)} names)",
                 level=logging.DEBUG)
        self.queue(P.pack_message(P.CONTROL_PACKAGE_SETUP_OUTPUTS,
                                  bytes([rid]) + ",".join(types).encode()))

    def setup_inputs(self, payload: bytes) -> None:
        srv = self.server
        names = tuple(n for n in payload.decode("ascii", "replace").split(",") if n)
        types = []
        for n in names:
            owner = srv.input_owner(n)
            if n not in P.INPUT_TYPES:
                types.append("NOT_FOUND")
            elif owner is not None and owner is not self:
                types.append("IN_USE")
            else:
                types.append(P.INPUT_TYPES[n])
        ok = bool(names) and not any(t in ("NOT_FOUND", "IN_USE") for t in types)
        rid = 0
        if ok:
            rid = len(self.inputs) + 1
            self.inputs[rid] = P.Recipe.build(rid, names, tuple(types))
            self.claimed.update(names)
        else:
            bad = [(n, t) for n, t in zip(names, types, strict=True)
                   if t in ("NOT_FOUND", "IN_USE")]
            owners = sorted({str(o.peer) for n in names
                             if (o := srv.input_owner(n)) is not None and o is not self})
            srv.note(f"rtde {self.peer}: input setup refused: {bad}"
                     + (f" (held by {', '.join(owners)})" if owners else ""))
        self.queue(P.pack_message(P.CONTROL_PACKAGE_SETUP_INPUTS,
                                  bytes([rid]) + ",".join(types).encode()))


class DashboardSession(_Conn):
    kind = "dashboard"

    def on_data(self, data: bytes) -> None:
        self.inbuf += data
        while b"\n" in self.inbuf:
            line, _, rest = bytes(self.inbuf).partition(b"\n")
            self.inbuf = bytearray(rest)
            cmd = line.decode("utf-8", "replace").strip()
            if not cmd:
                continue
            reply = self.server.dashboard(cmd)
            self.queue((reply + "\n").encode())
            if cmd.lower() in ("quit", "shutdown"):
                self.server.close_conn(self)
                return


class ScriptSession(_Conn):
    """Port 30003: accumulates text and hands over each complete program."""

    kind = "script"

    def on_data(self, data: bytes) -> None:
        self.inbuf += data
        while True:
            text = self.inbuf.decode("utf-8", "replace")
            stripped = text.lstrip()
            if not stripped:
                self.inbuf.clear()
                return
            head = stripped.split("\n", 1)[0]
            if head.startswith(("def ", "sec ")):
                end = _find_program_end(text)
                if end < 0:
                    return
                program, rest = text[:end], text[end:]
            else:
                if "\n" not in text:
                    return
                program, _, rest = text.partition("\n")
                rest = rest
            self.inbuf = bytearray(rest.encode("utf-8"))
            self.server.script_received(program)


def _find_program_end(text: str) -> int:
    """Index just past the line ``end`` at column 0 that closes a top-level program."""
    pos = 0
    first = True
    for line in text.splitlines(keepends=True):
        pos += len(line)
        if first:
            first = False
            continue
        if line.rstrip() == "end" and line.endswith("\n"):
            return pos
    return -1


class ControlSession(_Conn):
    kind = "control"

    def on_data(self, data: bytes) -> None:
        self.inbuf += data
        while b"\n" in self.inbuf:
            line, _, rest = bytes(self.inbuf).partition(b"\n")
            self.inbuf = bytearray(rest)
            if not line.strip():
                continue
            try:
                req = json.loads(line)
                if not isinstance(req, dict) or "cmd" not in req:
                    raise ValueError('expected a JSON object with a "cmd" key')
                reply = self.server.control(req)
                out = {"ok": True, **reply}
            except Exception as e:  # noqa: BLE001 - the reply carries every error
                out = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            self.queue((json.dumps(out) + "\n").encode())
            if self.server.stopping:
                return


class EmulatorServer:
    """Sockets and the real-time loop around a :class:`Controller`."""

    def __init__(self, controller: Controller, host: str = "127.0.0.2",
                 control_port: int = CONTROL_PORT, rtde_port: int = RTDE_PORT,
                 dashboard_port: int = DASHBOARD_PORT, script_port: int = SCRIPT_PORT,
                 on_note: Callable[[str], None] | None = None) -> None:
        self.ctl = controller
        self.host = host
        self.ports = {"rtde": rtde_port, "dashboard": dashboard_port, "script": script_port,
                      "control": control_port}
        self.frequency_hz = controller.settings.frequency_hz
        self.dt = 1.0 / self.frequency_hz
        self.sel = selectors.SelectSelector()  # microsecond timeouts (epoll rounds to 1 ms)
        self.listeners: dict[socket.socket, str] = {}
        self.conns: dict[socket.socket, _Conn] = {}
        self.rejected: set[str] = set()
        self.frozen = False
        # fault injection: new RTDE connections whose output recipe differs from this one
        # handshake but never get data
        self.freeze_new_except: tuple[str, ...] | None = None
        self.refuse_until = 0.0
        self.stopping = False
        self.on_note = on_note
        self.notes: collections.deque[str] = collections.deque(maxlen=200)
        n_hist = max(1, int(controller.settings.history_s * self.frequency_hz))
        self.history: collections.deque[tuple] = collections.deque(maxlen=n_hist)
        self.stats = {"ticks": 0, "sent_ticks": 0, "late_ticks": 0, "catch_up_ticks": 0,
                      "overruns": 0, "max_late_ms": 0.0, "packages_sent": 0,
                      "packages_dropped": 0, "connections": 0}
        self.t0 = 0.0

    # ------------------------------------------------------------------ set-up
    def start(self) -> None:
        for kind, port in self.ports.items():
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, port))
            except OSError as e:
                s.close()
                self.close()
                raise OSError(e.errno, f"cannot listen on {self.host}:{port} ({kind}): "
                                       f"{e.strerror}") from None
            s.listen(16)
            s.setblocking(False)
            self.listeners[s] = kind
            self.sel.register(s, selectors.EVENT_READ, ("listen", kind))

    def close(self) -> None:
        for c in list(self.conns.values()):
            self.close_conn(c)
        for s in list(self.listeners):
            try:
                self.sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        self.listeners.clear()

    def note(self, text: str, level: int = logging.INFO) -> None:
        log.log(level, text)
        if level >= logging.INFO:
            self.notes.append(f"{self.ctl.timestamp:.3f} {text}")
            if self.on_note:
                self.on_note(text)

    # ------------------------------------------------------------------ connections
    def _accept(self, lsock: socket.socket, kind: str) -> None:
        try:
            sock, peer = lsock.accept()
        except (BlockingIOError, InterruptedError):
            return
        if kind != "control" and time.monotonic() < self.refuse_until:
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        cls = {"rtde": RTDESession, "dashboard": DashboardSession, "script": ScriptSession,
               "control": ControlSession}[kind]
        conn = cls(self, sock, peer)
        self.conns[sock] = conn
        self.sel.register(sock, selectors.EVENT_READ, ("conn", conn))
        self.stats["connections"] += 1
        if kind == "dashboard":
            conn.queue(b"Connected: Universal Robots Dashboard Server\n")

    def want_write(self, conn: _Conn, on: bool) -> None:
        if conn.closed:
            return
        ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if on else 0)
        try:
            self.sel.modify(conn.sock, ev, ("conn", conn))
        except (KeyError, ValueError):
            pass

    def close_conn(self, conn: _Conn) -> None:
        if conn.closed:
            return
        conn.closed = True
        try:
            self.sel.unregister(conn.sock)
        except (KeyError, ValueError):
            pass
        try:
            conn.sock.close()
        except OSError:
            pass
        self.conns.pop(conn.sock, None)

    def input_owner(self, name: str) -> RTDESession | None:
        for c in self.conns.values():
            if isinstance(c, RTDESession) and name in c.claimed:
                return c
        return None

    def drop_connections(self, refuse_s: float = 0.0) -> int:
        n = 0
        for c in list(self.conns.values()):
            if c.kind != "control":
                self.close_conn(c)
                n += 1
        self.refuse_until = time.monotonic() + max(0.0, refuse_s)
        return n

    # ------------------------------------------------------------------ the loop
    def serve_forever(self, should_stop: Callable[[], bool] | None = None) -> None:
        self.t0 = time.monotonic()
        next_tick = self.t0 + self.dt
        while not self.stopping and not (should_stop and should_stop()):
            timeout = next_tick - time.monotonic()
            if timeout > 0:
                for key, mask in self.sel.select(timeout):
                    self._on_event(key, mask)
            now = time.monotonic()
            if now < next_tick:
                continue
            late = now - next_tick
            behind = int(late / self.dt)
            if late > MAX_CATCH_UP_S:
                self.stats["overruns"] += 1
                behind = 0
                next_tick = now
            for _ in range(behind):
                self.ctl.tick()
                self._record(None)
                self.stats["catch_up_ticks"] += 1
                next_tick += self.dt
            if late > 0.5 * self.dt:
                self.stats["late_ticks"] += 1
            self.stats["max_late_ms"] = max(self.stats["max_late_ms"], late * 1e3)
            self.ctl.tick()
            sent = self._send_outputs()
            self._record(sent)
            next_tick += self.dt
        self.close()

    def _on_event(self, key, mask) -> None:
        what, obj = key.data
        if what == "listen":
            self._accept(key.fileobj, obj)
            return
        conn: _Conn = obj
        if mask & selectors.EVENT_WRITE:
            conn.flush()
        if mask & selectors.EVENT_READ and not conn.closed:
            try:
                data = conn.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                self.close_conn(conn)
                return
            conn.on_data(data)

    def _send_outputs(self) -> float | None:
        self.stats["ticks"] += 1
        if self.frozen:
            return None
        tick = self.ctl.tick_count
        value = self.ctl.value
        any_sent = False
        t_send = time.monotonic()  # before the first byte goes out
        for c in list(self.conns.values()):
            if not isinstance(c, RTDESession) or not c.started or c.frozen:
                continue
            for ro in c.outputs.values():
                if tick % ro.period:
                    continue
                msg = ro.recipe.pack([value(n) for n in ro.recipe.names])
                if c.queue(msg, droppable=True):
                    self.stats["packages_sent"] += 1
                    any_sent = True
                else:
                    self.stats["packages_dropped"] += 1
        if any_sent:
            self.stats["sent_ticks"] += 1
            return t_send
        return None

    def _record(self, sent: float | None) -> None:
        v = self.ctl.values
        self.history.append((v["timestamp"], sent, v["actual_q"], v["actual_TCP_pose"],
                             v["speed_scaling"], v["target_speed_fraction"], v["robot_mode"],
                             v["safety_mode"], v["safety_status_bits"], v["robot_status_bits"],
                             v["runtime_state"], v["actual_digital_input_bits"]))

    # ------------------------------------------------------------------ programs
    def script_received(self, text: str) -> None:
        self.note(f"script received ({len(text)} chars): {text.strip().splitlines()[0][:60]!r}",
                  level=logging.DEBUG)
        self.last_script = text
        self.ctl.receive_script(text)

    # ------------------------------------------------------------------ dashboard
    def dashboard(self, cmd: str) -> str:
        ctl = self.ctl
        low = cmd.lower()
        st = ctl.settings
        if low == "polyscopeversion":
            return f"URSoftware {st.polyscope_version} (emulated)"
        if low == "version":
            return f"Version: {st.polyscope_version}"
        if low == "get serial number":
            return st.serial_number
        if low == "is in remote control":
            return "true" if st.remote_control else "false"
        if low == "get robot model":
            return ctl.cfg.robot.model.rstrip("e")
        if low == "robotmode":
            return f"Robotmode: {P.ROBOT_MODE.get(ctl.robot_mode)}"
        if low == "safetymode":
            return f"Safetymode: {P.SAFETY_MODE.get(ctl.safety_mode)}"
        if low == "safetystatus":
            return f"Safetystatus: {P.SAFETY_MODE.get(ctl.safety_mode)}"
        if low == "programstate":
            name = ctl.program_name if ctl.program else "<unnamed>"
            return f"{P.RUNTIME_STATE.get(ctl.runtime_state)} {name}"
        if low == "running":
            return f"Program running: {'true' if ctl.runtime_state == 2 else 'false'}"
        if low == "get loaded program":
            return "No program loaded"
        if low == "isprogramsaved":
            return "true <unnamed>"
        if low.startswith("load "):
            return f"File not found: {cmd[5:]}"
        if low == "quit":
            return "Disconnected"
        if low.startswith("addtolog"):
            return "Added log message"
        if low.startswith("popup"):
            return "showing popup"
        if low == "close popup":
            return "closing popup"
        if low == "close safety popup":
            return "closing safety popup"
        remote_only = ("play", "stop", "pause", "power on", "power off", "brake release",
                       "unlock protective stop", "restart safety", "shutdown")
        if low in remote_only and not st.remote_control:
            return f"Failed to execute: {cmd}: the robot is in local control"
        if low == "stop":
            ctl.stop_program("dashboard stop")
            return "Stopped"
        if low == "pause":
            return "Pausing program" if ctl.pause_program() else "Failed to execute: pause"
        if low == "play":
            return "Starting program" if ctl.resume_program() else "Failed to execute: play"
        if low == "unlock protective stop":
            return ctl.unlock_protective_stop(enforce_delay=True)
        if low == "power on":
            return ctl.power_on()
        if low == "brake release":
            return ctl.brake_release()
        if low == "power off":
            return ctl.power_off()
        if low == "restart safety":
            return "Restarting safety"
        if low == "shutdown":
            return "Shutting down"
        return f"could not understand: '{cmd}'"

    # ------------------------------------------------------------------ control channel
    def control(self, req: dict) -> dict:
        ctl = self.ctl
        cmd = req["cmd"]
        if cmd == "ping":
            return {"timestamp": ctl.timestamp}
        if cmd == "status":
            st = ctl.status()
            st.update({"frozen": self.frozen, "rejected": sorted(self.rejected),
                       "sessions": collections.Counter(c.kind for c in self.conns.values()),
                       "stats": dict(self.stats), "notes": list(self.notes)[-20:],
                       "host": self.host, "frequency_hz": self.frequency_hz,
                       "version": list(ctl.settings.version),
                       "monotonic_s": time.monotonic()})
            return st
        if cmd == "history":
            since = float(req.get("since_timestamp", -1.0))
            limit = int(req.get("limit", len(self.history)))
            rows = [r for r in self.history if r[0] > since][:limit]
            return {"fields": list(HISTORY_FIELDS), "rows": [list(r) for r in rows]}
        if cmd == "motion_log":
            return {"motions": ctl.motion_log()}
        if cmd == "set_human":
            ctl.set_human(req.get("position_m"), req.get("walk"), req.get("hidden"))
            return {"human_position_m": [float(v) for v in ctl.cell.human.pos]}
        if cmd == "set_digital_input":
            if "duration_s" in req:
                ctl.pulse_digital_input(int(req["index"]), float(req["duration_s"]))
            else:
                ctl.set_digital_input(int(req["index"]), bool(req.get("value", True)))
            return {"digital_inputs": ctl.digital_inputs}
        if cmd == "set_digital_inputs":
            bits = int(req["bits"])
            if not 0 <= bits < 2 ** 64:
                raise ValueError("bits must fit in 64 bits")
            ctl.digital_inputs = bits
            return {"digital_inputs": ctl.digital_inputs}
        if cmd == "set_speed_slider":
            frac = float(req["fraction"])
            if not 0.0 <= frac <= 1.0:
                raise ValueError(f"fraction must be in [0, 1], got {frac}")
            ctl.speed_slider = frac
            return {"speed_slider": frac}
        if cmd == "protective_stop":
            ctl.protective_stop(req.get("reason", "fault injected"))
            return {}
        if cmd in ("unlock_protective_stop", "release_protective_stop"):
            return {"answer": ctl.unlock_protective_stop(enforce_delay=False)}
        if cmd == "emergency_stop":
            ctl.emergency_stop()
            return {}
        if cmd == "release_emergency_stop":
            ctl.release_emergency_stop()
            return {}
        if cmd == "power_on":  # the operator on the pendant: power on and release the brakes
            return {"answer": ctl.power_on() + "; " + ctl.brake_release()}
        if cmd == "drop":
            n = self.drop_connections(float(req.get("refuse_s", 0.0)))
            return {"closed": n}
        if cmd == "freeze":
            self.frozen = True
            return {}
        if cmd == "freeze_new":
            # RTDE connections set up from now on handshake but get no data (a controller that
            # hangs half-way), except those whose output recipe is exactly ``unless_recipe``;
            # existing connections keep streaming
            self.freeze_new_except = tuple(req.get("unless_recipe", ()))
            return {}
        if cmd == "unfreeze":
            self.frozen = False
            self.freeze_new_except = None
            for c in self.conns.values():
                if isinstance(c, RTDESession):
                    c.frozen = False
            return {}
        if cmd == "stop_program":
            ctl.stop_program(req.get("reason", "stopped on the teach pendant"))
            return {}
        if cmd == "reject_variable":
            self.rejected.add(str(req["name"]))
            return {"rejected": sorted(self.rejected)}
        if cmd == "accept_variable":
            self.rejected.discard(str(req["name"]))
            return {"rejected": sorted(self.rejected)}
        if cmd == "set_remote_control":
            ctl.settings.remote_control = bool(req["enabled"])
            return {"remote_control": ctl.settings.remote_control}
        if cmd == "refuse_scripts":
            ctl.refuse_scripts = bool(req["enabled"])
            return {"refuse_scripts": ctl.refuse_scripts}
        if cmd == "sessions":
            out = []
            for c in self.conns.values():
                d = {"kind": c.kind, "peer": list(c.peer)}
                if isinstance(c, RTDESession):
                    d.update(protocol_version=c.protocol_version, started=c.started,
                             packages_in=c.packages_in,
                             outputs={str(k): {"names": list(r.recipe.names),
                                               "period_ticks": r.period}
                                      for k, r in c.outputs.items()},
                             inputs={str(k): list(r.names) for k, r in c.inputs.items()})
                out.append(d)
            return {"sessions": out}
        if cmd == "last_script":
            return {"script": getattr(self, "last_script", "")}
        if cmd == "shutdown":
            self.stopping = True
            return {}
        raise ValueError(f"unknown control command {cmd!r}")
