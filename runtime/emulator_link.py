"""The UR controller emulator behind the ``emulator`` backend: started by the run itself, or
one already running that the station file names.

- No ``[robot] host`` in the station file (the default): the backend starts the emulator
  (``sim_backends.ur_emulator``, a separate process, the same program as ``hrc-cell
  emulator``) on a free loopback address (127.0.0.2 unless that one is taken), for the cell
  being run and with the station's TCP offset and control port; it waits until the emulator
  listens, and stops it when the backend closes. The emulator also exits by itself when the
  process that started it dies, so a killed run leaves nothing behind.
- ``[robot] host`` set: an emulator the user started there (``hrc-cell emulator --host HOST
  ...``). Before anything connects, its control channel is asked for its status; when nothing
  answers, the error says which command starts it (or to leave ``robot.host`` out).

:func:`open_emulator` does either; ``runtime.backends`` calls it when the backend connects.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

from drivers.base import DeviceError
from runtime.config import CellConfig, ConfigError, scenario_path
from runtime.controller.settings import StationConfig

DEFAULT_HOST = "127.0.0.2"
START_TIMEOUT_S = 60.0  # the emulator is a Python process: its start-up is slow on a busy machine


class EmulatorNotRunning(DeviceError):
    """The station names an emulator that does not answer (the message says how to start it)."""


def scenario_arg(cfg: CellConfig) -> str:
    """What to pass as ``--scenario``: the packaged scenario's name, else the cell file."""
    try:
        if scenario_path(cfg.name).resolve() == Path(cfg.source).resolve():
            return cfg.name
    except ConfigError:  # not a packaged scenario's name: the file it came from
        pass
    return str(cfg.source)


def _tcp_offset_args(station: StationConfig) -> list[str]:
    tcp = station.robot.fields.get("tcp_offset")
    if tcp is None or not any(float(v) != 0.0 for v in tcp):
        return []
    return ["--tcp-offset=" + ",".join(repr(float(v)) for v in tcp)]


def emulator_args(cfg: CellConfig, station: StationConfig) -> list[str]:
    """The ``hrc-cell emulator`` options (other than ``--host``) that fit this cell and
    station: the scenario, the control port when not the default, the TCP offset when set."""
    args = ["--scenario", scenario_arg(cfg)]
    if station.emulator_control_port != 30100:
        args += ["--control-port", str(station.emulator_control_port)]
    return args + _tcp_offset_args(station)


def emulator_command(cfg: CellConfig, station: StationConfig, host: str) -> str:
    """The command line that starts an emulator this run can connect to."""
    return shlex.join(["hrc-cell", "emulator", "--host", host, *emulator_args(cfg, station)])


@dataclass
class EmulatorLink:
    """Where the emulator is and, when this run started it, its process."""

    host: str
    control_port: int
    started: bool  # True: this run starts it (and stops it); False: the station's, running
    command: str  # the `hrc-cell emulator ...` command for this cell and station
    source: str = "(defaults)"  # the station file, for messages
    scenario: str = ""  # started: the --scenario it runs
    extra_args: tuple[str, ...] = ()  # started: e.g. the station's --tcp-offset
    process: object | None = None  # sim_backends.ur_emulator.process.EmulatorProcess

    def open(self) -> None:
        """Start the emulator (ours) or check that it answers (the station's)."""
        from sim_backends.ur_emulator.process import (
            EmulatorControl,
            EmulatorError,
            EmulatorProcess,
        )

        if not self.started:
            ctl = EmulatorControl(self.host, self.control_port, timeout_s=3.0)
            try:
                ctl.status()
            except EmulatorError as e:
                cause = e.__cause__ or e
                why = getattr(cause, "strerror", None) or str(cause)
                raise EmulatorNotRunning(
                    f"{self.source}: robot.host: no UR controller emulator answers at "
                    f"{self.host} (control channel port {self.control_port}: {why}); start it "
                    f"first with `{self.command}`, or leave robot.host out of the station file "
                    "and `hrc-cell run --backend emulator` starts one itself") from None
            finally:
                ctl.close()
            return
        if self.process is not None:
            return
        proc = EmulatorProcess(self.host, scenario=self.scenario,
                               control_port=self.control_port, extra_args=list(self.extra_args),
                               start_timeout_s=START_TIMEOUT_S)
        try:
            proc.start()
        except EmulatorError as e:
            raise DeviceError(f"the emulator backend could not start the UR controller "
                              f"emulator ({self.command}): {e}") from None
        self.process = proc
        print(f"UR controller emulator started on {self.host} (pid {proc.ready.get('pid')}, "
              f"scenario {self.scenario}); it stops with this run", file=sys.stderr)

    def close(self) -> None:
        """Stop the emulator if this run started it (the station's keeps running)."""
        proc, self.process = self.process, None
        if proc is not None:
            proc.stop()


def emulator_link(cfg: CellConfig, station: StationConfig) -> EmulatorLink:
    """The emulator this station asks for: the one at ``[robot] host``, or one to start on a
    free loopback address (chosen now, started by :meth:`EmulatorLink.open`)."""
    from sim_backends.ur_emulator.process import free_loopback_host

    if station.robot.host:
        host = station.robot.host
        return EmulatorLink(host, station.emulator_control_port, False,
                            emulator_command(cfg, station, host), station.source)
    # 127.0.0.2 when free (the address the README and `hrc-cell emulator` default to), else
    # the next free 127.0.x.y
    host = free_loopback_host(0, range(250 * 250))
    return EmulatorLink(host, station.emulator_control_port, True,
                        emulator_command(cfg, station, host), station.source,
                        scenario=scenario_arg(cfg), extra_args=tuple(_tcp_offset_args(station)))
