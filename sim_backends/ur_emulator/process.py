"""Start the UR controller emulator as a separate process and talk to its control channel.

    with EmulatorProcess(host="127.0.0.5") as emu:
        emu.control.set_human([0.6, 0.4, 0.25])
        emu.control.protective_stop()
        ...

The process is always killed on exit (terminate, then kill), and it also exits by itself when
the process that started it dies (``--parent-pid``), so a crashed test run leaves nothing
behind. ``EmulatorControl`` is a small blocking JSON-lines client with a timeout on every
call; it never talks RTDE.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

RTDE_PORT = 30004  # fixed in ur_rtde: parallel emulators differ by their loopback address


def free_loopback_host(second_octet: int, numbers: Iterable[int] = range(1000)) -> str:
    """The first address 127.<second_octet>.<n // 250>.<2 + n % 250>, n from ``numbers``, where
    nothing listens on the RTDE port (callers pick a second octet of their own, e.g. derived
    from their pid, so that test sessions and benchmarks can run side by side)."""
    for n in numbers:
        host = f"127.{second_octet}.{n // 250}.{2 + n % 250}"
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.bind((host, RTDE_PORT))
            return host
        except OSError:
            continue
        finally:
            s.close()
    raise RuntimeError(f"no free loopback address 127.{second_octet}.x.y for an emulator")


class EmulatorError(RuntimeError):
    """The emulator did not start, or its control channel refused a command."""


class EmulatorControl:
    """Client of the emulator's control channel (one request, one reply, JSON lines)."""

    def __init__(self, host: str, port: int = 30100, timeout_s: float = 5.0) -> None:
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""
        self._lock = threading.Lock()

    def _connect(self) -> socket.socket:
        if self._sock is None:
            self._sock = socket.create_connection((self.host, self.port), self.timeout_s)
            self._sock.settimeout(self.timeout_s)
            self._buf = b""
        return self._sock

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def call(self, cmd: str, **args) -> dict:
        """Send one command; returns the reply, raises EmulatorError when it failed."""
        with self._lock:
            try:
                sock = self._connect()
                sock.sendall((json.dumps({"cmd": cmd, **args}) + "\n").encode())
                while b"\n" not in self._buf:
                    chunk = sock.recv(1 << 20)
                    if not chunk:
                        raise ConnectionError("control channel closed")
                    self._buf += chunk
            except OSError as e:
                self.close()
                raise EmulatorError(f"emulator control channel {self.host}:{self.port}: "
                                    f"{cmd}: {e}") from e
            line, _, self._buf = self._buf.partition(b"\n")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise EmulatorError(f"emulator refused {cmd!r}: {reply.get('error')}")
        return reply

    # conveniences -------------------------------------------------------------
    def status(self) -> dict:
        return self.call("status")

    def history(self, since_timestamp: float = -1.0, limit: int | None = None) -> list[dict]:
        args = {"since_timestamp": since_timestamp}
        if limit is not None:
            args["limit"] = limit
        r = self.call("history", **args)
        fields = r["fields"]
        return [dict(zip(fields, row, strict=True)) for row in r["rows"]]

    def motion_log(self) -> list[dict]:
        return self.call("motion_log")["motions"]

    def set_human(self, position_m: Sequence[float] | None = None, walk: bool | None = None,
                  hidden: bool | None = None) -> dict:
        args: dict = {}
        if position_m is not None:
            args["position_m"] = [float(v) for v in position_m]
        if walk is not None:
            args["walk"] = walk
        if hidden is not None:
            args["hidden"] = hidden
        return self.call("set_human", **args)

    def set_digital_input(self, index: int, value: bool = True,
                          duration_s: float | None = None) -> dict:
        args: dict = {"index": index, "value": value}
        if duration_s is not None:
            args["duration_s"] = duration_s
        return self.call("set_digital_input", **args)

    def set_digital_inputs(self, bits: int) -> dict:
        return self.call("set_digital_inputs", bits=bits)

    def set_speed_slider(self, fraction: float) -> dict:
        return self.call("set_speed_slider", fraction=fraction)

    def protective_stop(self) -> dict:
        return self.call("protective_stop")

    def unlock_protective_stop(self) -> dict:
        return self.call("unlock_protective_stop")

    def emergency_stop(self) -> dict:
        return self.call("emergency_stop")

    def release_emergency_stop(self) -> dict:
        return self.call("release_emergency_stop")

    def power_on(self) -> dict:
        return self.call("power_on")

    def drop(self, refuse_s: float = 0.0) -> dict:
        return self.call("drop", refuse_s=refuse_s)

    def freeze(self) -> dict:
        return self.call("freeze")

    def freeze_new(self, unless_recipe: Sequence[str] = ()) -> dict:
        return self.call("freeze_new", unless_recipe=list(unless_recipe))

    def unfreeze(self) -> dict:
        return self.call("unfreeze")

    def stop_program(self) -> dict:
        return self.call("stop_program")

    def reject_variable(self, name: str) -> dict:
        return self.call("reject_variable", name=name)

    def accept_variable(self, name: str) -> dict:
        return self.call("accept_variable", name=name)

    def set_remote_control(self, enabled: bool) -> dict:
        return self.call("set_remote_control", enabled=enabled)

    def refuse_scripts(self, enabled: bool) -> dict:
        return self.call("refuse_scripts", enabled=enabled)

    def wait_for(self, predicate, timeout_s: float = 5.0, poll_s: float = 0.01) -> dict:
        """Poll ``status`` until ``predicate(status)`` is true; returns that status."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.status()
            if predicate(st):
                return st
            if time.monotonic() > deadline:
                raise EmulatorError(f"emulator: condition not met within {timeout_s} s; "
                                    f"last status: runtime={st['runtime_state_name']} "
                                    f"safety={st['safety_mode_name']} "
                                    f"motion={st['motion_state']}")
            time.sleep(poll_s)


class EmulatorProcess:
    """The emulator in a child process, listening on ``host`` (a 127.x.y.z address)."""

    def __init__(self, host: str = "127.0.0.2", scenario: str = "paper-real",
                 controller_version: str = "5.15.0.0", control_port: int = 30100,
                 extra_args: Sequence[str] = (), start_timeout_s: float = 20.0,
                 log_path: str | Path | None = None) -> None:
        self.host = host
        self.control_port = control_port
        self.args = [sys.executable, "-m", "sim_backends.ur_emulator", "--host", host,
                     "--scenario", scenario, "--controller-version", controller_version,
                     "--control-port", str(control_port), "--parent-pid", str(os.getpid()),
                     *extra_args]
        self.start_timeout_s = start_timeout_s
        self.log_path = Path(log_path) if log_path else None
        self.proc: subprocess.Popen | None = None
        self.ready: dict = {}
        self.control = EmulatorControl(host, control_port)
        self._stderr_lines: list[str] = []

    def start(self) -> EmulatorProcess:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        stderr = open(self.log_path, "w") if self.log_path else subprocess.PIPE  # noqa: SIM115
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=stderr,
                                     env=env, text=True, start_new_session=True)
        if stderr is subprocess.PIPE:
            threading.Thread(target=self._drain_stderr, daemon=True).start()
        line_holder: list[str] = []
        reader = threading.Thread(target=lambda: line_holder.append(
            self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(self.start_timeout_s)
        line = line_holder[0] if line_holder else ""
        if not line.startswith("READY "):
            code = self.proc.poll()
            self.stop()
            err = "".join(self._stderr_lines[-20:]).strip()
            raise EmulatorError(f"emulator on {self.host} did not start (exit code {code}): "
                                f"{err or line.strip() or 'no output'}")
        self.ready = json.loads(line[len("READY "):])
        threading.Thread(target=self._drain_stdout, daemon=True).start()
        return self

    def _drain_stderr(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        for line in self.proc.stderr:
            self._stderr_lines.append(line)
            if len(self._stderr_lines) > 500:
                del self._stderr_lines[:100]

    def _drain_stdout(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for _ in self.proc.stdout:
            pass

    @property
    def stderr_tail(self) -> str:
        return "".join(self._stderr_lines[-40:])

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 3.0) -> None:
        """Terminate, then kill; always leaves no process behind."""
        self.control.close()
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout_s)
        for f in (p.stdout, p.stderr):
            try:
                if f:
                    f.close()
            except OSError:
                pass

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
