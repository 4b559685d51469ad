"""ur_rtde's interfaces in processes of their own, one process per interface.

Why. ``RTDEControlInterface`` (ur_rtde 1.6.5) reconnects by itself, from its receive thread,
when its stream stops: after a frozen stream its reconnect returns into the old receive loop
while the thread it started runs the same loop on the same connection, the two race on the
socket, and the next reconnect replaces the socket under the other: a segfault in
``RTDE::isDataAvailable`` (seen in tests/ur/test_faults.py::test_frozen_stream, in about one
run in eight on a quiet machine, more under load; the core dump showed one thread of the
control library in ``reconnect()`` and the other in ``isDataAvailable``). ``disconnect()`` cannot
stop it (it joins the newest thread only, and the reconnect restarts the loop), and in our
process the crash takes the cell down with it. Here a disposed interface is ended with its
process: every thread of it stops, and the operating system closes its connections, which is
what the controller sees when a cell PC unplugs. Constructors also no longer hold the
controller's GIL: a constructor that does not return is bounded and its process killed.

The receive interface lives in one too (:class:`RemoteReceiver`): that process polls it every
``poll_s`` (0.4 ms) and sends each new package, with the time it was first seen, in small
batches; the driver's reader thread only waits on the pipe. The 500 Hz polling is then off the
driver's GIL (a reader that waited for it longer than 2 ms missed packages), and ur_rtde's own
receive thread runs at the receiver's nice value (``reader_nice``). A receiver is never
reconnected: a new connection is a new process, so ``reconnect()`` (which can block forever
against a controller that handshakes and sends nothing) is never called.

Protocol: the parent writes length-prefixed pickles to the child's stdin, first what to build,
then (interfaces) ``(method, args)``; the child answers on a copy of its stdout (its own stdout,
where ur_rtde prints, goes to stderr). ``disconnect()`` ends the process (no graceful ur_rtde
disconnect: it can block as long as the controller is frozen, and it changes nothing the
controller sees). A child whose parent is gone ends itself.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time

__all__ = ["RemoteInterface", "RemoteInterfaceError", "RemoteReceiver"]

_HEADER = struct.Struct("<I")


class RemoteInterfaceError(RuntimeError):
    """The interface's process ended (killed, disposed of, or crashed) or did not answer."""


class AsyncStatus:
    """What the driver reads of ``getAsyncOperationProgressEx()``, rebuilt in the driver's
    process from the child's plain answer."""

    __slots__ = ("_op", "_running")

    def __init__(self, op: int, running: bool) -> None:
        self._op, self._running = op, running

    def operationId(self) -> int:  # noqa: N802 - ur_rtde's name
        return self._op

    def isAsyncOperationRunning(self) -> bool:  # noqa: N802 - ur_rtde's name
        return self._running


_ASYNC = "__async_status__"
_STATUS = "__status__"


def _plain(value):
    """A result the parent can unpickle without ur_rtde's classes."""
    if value is None or isinstance(value, (bool, int, float, str, bytes)):
        return value
    if hasattr(value, "operationId") and hasattr(value, "isAsyncOperationRunning"):
        return {_ASYNC: (int(value.operationId()), bool(value.isAsyncOperationRunning()))}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _write(fd: int, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                raise TimeoutError
        chunk = os.read(fd, n - len(buf))
        if not chunk:
            raise EOFError
        buf += chunk
    return bytes(buf)


def _read(fd: int, deadline: float | None = None):
    (n,) = _HEADER.unpack(_read_exact(fd, _HEADER.size, deadline))
    return pickle.loads(_read_exact(fd, n, deadline))


_BUILTIN_ERRORS = {"RuntimeError": RuntimeError, "ValueError": ValueError,
                   "TypeError": TypeError, "OverflowError": OverflowError,
                   "IndexError": IndexError}


def _raise(kind: str, text: str) -> None:
    raise _BUILTIN_ERRORS.get(kind, RuntimeError)(text)


class _Child:
    """A child process running this file, built by its first message; ended by ``_end``."""

    def __init__(self, spec: dict, timeout_s: float) -> None:
        name = spec.get("cls", "RTDEReceiveInterface")
        self.what = f"{name}({spec.get('host', '')})"
        self._lock = threading.Lock()
        self._ended = False
        self._proc = subprocess.Popen(
            [sys.executable, "-I", os.path.abspath(__file__)], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, close_fds=True)
        self._out, self._in = self._proc.stdin.fileno(), self._proc.stdout.fileno()
        try:
            _write(self._out, spec)
            reply = _read(self._in, time.monotonic() + timeout_s)
        except TimeoutError:
            self._end()
            raise RuntimeError(f"timeout connecting: {name} did not connect within "
                               f"{timeout_s:g} s (its process was ended)") from None
        except (EOFError, OSError) as e:
            code = self._end()
            raise RemoteInterfaceError(f"{name}: its process ended while connecting "
                                       f"(exit code {code}, {type(e).__name__})") from None
        if reply[0] != "ok":
            self._end()
            _raise(reply[1], reply[2])
        self.info = reply[1] or {}

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return not self._ended and self._proc.poll() is None

    def exit_text(self) -> str:
        """How the process ended, for messages: "killed by signal 9", "exit code 1"."""
        code = self._proc.poll()
        if code is None:
            return "ended by the driver" if self._ended else "running"
        return f"killed by signal {-code}" if code < 0 else f"exit code {code}"

    def disconnect(self) -> bool:
        """End the process (its connections close with it). Never blocks long."""
        self._end()
        return True

    def _end(self) -> int | None:
        self._ended = True
        p = self._proc
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGKILL)
            except ProcessLookupError:  # pragma: no cover - ended just now
                pass
        try:
            code = p.wait(5.0)
        except subprocess.TimeoutExpired:  # pragma: no cover - a kernel that does not kill
            code = None
        for f in (p.stdin, p.stdout):
            try:
                f.close()
            except OSError:
                pass
        return code

    def __del__(self) -> None:
        try:
            if not self._ended:
                self._end()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


class RemoteInterface(_Child):
    """A ur_rtde interface (``module.cls(*args)``) living in its own process; its methods are
    called as on the interface itself (one call at a time; ``disconnect()`` ends the process,
    also while a call is under way, which then raises :class:`RemoteInterfaceError`).

    Raises what the constructor raised (the same built-in type and text, so the driver's error
    mapping reads it as before), or ``RuntimeError("timeout connecting ...")`` when it did not
    return within ``timeout_s``."""

    def __init__(self, module: str, cls: str, args: tuple, timeout_s: float) -> None:
        super().__init__({"kind": "interface", "module": module, "cls": cls,
                          "args": tuple(args), "host": args[0] if args else ""}, timeout_s)

    def call(self, name: str, *args):
        """``name(*args)`` on the interface, in its process; waits for the answer."""
        with self._lock:
            if self._ended:
                raise RemoteInterfaceError(f"{self.what}: disposed of")
            try:
                _write(self._out, (name, args))
                reply = _read(self._in)
            except (EOFError, OSError, ValueError):
                code = self._end()
                raise RemoteInterfaceError(
                    f"{self.what}.{name}(): its process ended (exit code {code})") from None
        if reply[0] == "ok":
            res = reply[1]
            if isinstance(res, dict) and _ASYNC in res:
                return AsyncStatus(*res[_ASYNC])
            return res
        _raise(reply[1], reply[2])

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args: self.call(name, *args)

    def isConnected(self) -> bool:  # noqa: N802 - ur_rtde's name
        return self.alive and bool(self.call("isConnected"))

    def status(self) -> tuple[AsyncStatus, bool]:
        """``getAsyncOperationProgressEx()`` and ``isConnected()`` in one round trip (the
        driver's worker asks for both every few milliseconds)."""
        op, running, connected = self.call(_STATUS)
        return AsyncStatus(op, running), bool(connected)


class RemoteReceiver(_Child):
    """``RTDEReceiveInterface(host, frequency_hz, recipe)`` in its own process, polled there
    every ``poll_s``; :meth:`next_message` returns what it sent: ``("pkgs", [(controller
    timestamp, values, speed_scaling_combined, monotonic time first seen), ...])`` or
    ``("conn", connected)``. ``nice``: the process's nice value (0: the parent's); refused,
    ``info["nice_error"]`` says why and it runs at the parent's. ``info["connected"]``: the
    interface's isConnected() after its constructor (False: it got no data)."""

    def __init__(self, host: str, frequency_hz: float, recipe: list[str], *, poll_s: float,
                 nice: int, timeout_s: float, flush_s: float = 0.004) -> None:
        super().__init__({"kind": "receiver", "host": host, "frequency_hz": frequency_hz,
                          "recipe": list(recipe), "poll_s": poll_s, "nice": nice,
                          "flush_s": flush_s}, timeout_s)

    def next_message(self, timeout_s: float):
        """The next message, None after ``timeout_s`` without one; EOFError once ended."""
        if self._ended:
            raise EOFError
        try:
            ready, _, _ = select.select([self._in], [], [], timeout_s)
        except (OSError, ValueError):
            raise EOFError from None
        if not ready:
            return None
        try:
            return _read(self._in)
        except (OSError, ValueError):
            raise EOFError from None


# ----------------------------------------------------------------------------- the child
_FIELDS = ("getActualQ", "getActualTCPPose", "getSpeedScaling", "getTargetSpeedFraction",
           "getRobotMode", "getSafetyMode", "getRobotStatus", "getSafetyStatusBits",
           "getRuntimeState", "getActualDigitalInputBits")


def _receive_loop(fd_out: int, spec: dict) -> None:  # pragma: no cover - in the child
    import rtde_receive

    nice_error = None
    if spec["nice"]:
        try:  # before the interface: ur_rtde's own receive thread inherits it
            os.setpriority(os.PRIO_PROCESS, 0, spec["nice"])
        except OSError as e:
            nice_error = e.strerror
    try:
        r = rtde_receive.RTDEReceiveInterface(spec["host"], spec["frequency_hz"],
                                              spec["recipe"])
    except Exception as e:  # noqa: BLE001 - handed to the parent
        _write(fd_out, ("err", type(e).__name__, str(e)))
        os._exit(0)
    connected = bool(r.isConnected())
    _write(fd_out, ("ok", {"connected": connected, "nice_error": nice_error}))
    getters = [getattr(r, name) for name in _FIELDS]
    poll_s, flush_s, parent = spec["poll_s"], spec["flush_s"], os.getppid()
    # after a package the next is one period away: half a period's sleep, then poll_s polls
    # (fewer wake-ups, still well inside the window before the next package replaces it)
    hz = spec["frequency_hz"] if spec["frequency_hz"] > 0 else 500.0
    after_package_s = max(poll_s, 0.5 / hz)
    last_ts, batch, n = None, [], 0
    while True:
        pause = poll_s
        try:
            ts = r.getTimestamp()
            # ts 0: the client's empty state (no package since it connected), never a reading
            if ts != last_ts and ts > 0.0:
                t_obs = time.monotonic()
                for _ in range(4):  # one consistent package: the timestamp before and after
                    ts = r.getTimestamp()
                    vals = tuple(g() for g in getters)
                    if r.getTimestamp() == ts:
                        break
                combined = r.getSpeedScalingCombined()
                if ts > 0.0:
                    last_ts = ts
                    batch.append((ts, vals, combined, t_obs))
                    pause = after_package_s
            n += 1
            if n % 64 == 0:
                now_conn = bool(r.isConnected())
                if now_conn != connected:
                    connected = now_conn
                    _write(fd_out, ("conn", connected))
                if os.getppid() != parent:
                    os._exit(0)  # the driver's process is gone
        except OSError:
            os._exit(0)  # the pipe: the parent is gone
        except Exception:  # noqa: BLE001 - a dead client: the parent's watchdog sees no data
            if connected:
                connected = False
                try:
                    _write(fd_out, ("conn", False))
                except OSError:
                    os._exit(0)
            time.sleep(0.01)
        if batch and time.monotonic() - batch[0][3] >= flush_s:
            try:
                _write(fd_out, ("pkgs", batch))
            except OSError:
                os._exit(0)
            batch = []
        time.sleep(pause)


def _child_main() -> None:  # pragma: no cover - runs in the interface's process
    import importlib

    fd_in = sys.stdin.fileno()
    fd_out = os.dup(1)
    os.dup2(2, 1)  # ur_rtde prints on stdout: keep it off the answers
    sys.stdout = sys.stderr  # unbuffered here: nothing lost when the process is ended
    try:
        spec = _read(fd_in)
    except (EOFError, OSError):
        os._exit(0)
    if spec["kind"] == "receiver":
        _receive_loop(fd_out, spec)
        os._exit(0)
    try:
        obj = getattr(importlib.import_module(spec["module"]), spec["cls"])(*spec["args"])
    except Exception as e:  # noqa: BLE001 - handed to the parent
        _write(fd_out, ("err", type(e).__name__, str(e)))
        os._exit(0)
    _write(fd_out, ("ok", None))
    while True:
        try:
            name, call_args = _read(fd_in)
        except (EOFError, OSError):
            os._exit(0)  # the parent is gone: no destructor (it can block), just end
        try:
            if name == _STATUS:
                st = obj.getAsyncOperationProgressEx()
                res = ("ok", (int(st.operationId()), bool(st.isAsyncOperationRunning()),
                              bool(obj.isConnected())))
            else:
                res = ("ok", _plain(getattr(obj, name)(*call_args)))
        except Exception as e:  # noqa: BLE001 - handed to the parent
            res = ("err", type(e).__name__, str(e))
        try:
            _write(fd_out, res)
        except OSError:
            os._exit(0)
        except Exception:  # noqa: BLE001 - an answer pickle cannot carry: say so
            _write(fd_out, ("err", "TypeError", f"{name}() returned a "
                                                f"{type(res[1]).__name__}, which cannot be "
                                                "sent to the driver's process"))


if __name__ == "__main__":  # pragma: no cover
    _child_main()
