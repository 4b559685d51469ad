"""``hrc-cell emulator``: run the UR controller emulator in the foreground.

    hrc-cell emulator --host 127.0.0.2 --scenario paper-real
    hrc-cell emulator --host 127.0.0.3 --controller-version 3.15.0.0     # a CB3: 125 Hz

Then point ur_rtde (or ``drivers.ur.URRobot``) at the host. When it listens it prints one line
``READY {json}`` on stdout (the launcher in ``process.py`` waits for it). The control channel
(``--control-port``, JSON lines) places the operator and injects faults; see
``sim_backends/ur_emulator/server.py`` for its commands.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, "
                                         f"got {text!r}") from None
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} numbers, got {len(vals)}")
    return vals


def _version(text: str) -> tuple[int, int, int, int]:
    try:
        parts = [int(v) for v in text.split(".")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--controller-version: expected e.g. 5.15.0.0, got "
                                         f"{text!r}") from None
    if not 2 <= len(parts) <= 4:
        raise argparse.ArgumentTypeError(f"--controller-version: expected 2 to 4 numbers, got "
                                         f"{text!r}")
    parts += [0] * (4 - len(parts))
    return parts[0], parts[1], parts[2], parts[3]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.2",
                   help="loopback address to listen on (any 127.x.y.z; default 127.0.0.2)")
    p.add_argument("--scenario", default="paper-real",
                   help="packaged scenario name or a cell TOML file (default paper-real)")
    p.add_argument("--controller-version", type=_version, default=(5, 15, 0, 0),
                   help="reported PolyScope/controller version (default 5.15.0.0; major > 3 "
                        "streams at 500 Hz, a CB3 3.x at 125 Hz)")
    p.add_argument("--frequency", type=float, default=None,
                   help="control cycle in Hz (default: 500 for e-Series, 125 for CB3)")
    p.add_argument("--control-port", type=int, default=30100,
                   help="TCP port of the JSON control channel (default 30100)")
    p.add_argument("--tcp-offset", type=lambda t: _floats(t, 6, "--tcp-offset"),
                   default=(0.0,) * 6, help="TCP in the flange frame: x,y,z,rx,ry,rz")
    p.add_argument("--human", choices=("fed", "walk"), default="fed",
                   help="fed: the control channel places the operator; walk: the scenario's "
                        "simulated operator walks (default fed)")
    p.add_argument("--human-position", type=lambda t: _floats(t, 3, "--human-position"),
                   default=None, help="fed operator's start x,y,z (default: start area)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--local-control", action="store_true",
                   help="start in local control (ur_rtde then refuses to connect)")
    p.add_argument("--pstop-unlock-delay-s", type=float, default=5.0,
                   help="how long after a protective stop the dashboard may unlock it")
    p.add_argument("--script-start-delay-s", type=float, default=0.05)
    p.add_argument("--serial-number", default="20235500001")
    p.add_argument("--history-s", type=float, default=10.0,
                   help="seconds of sent stream kept for the control channel's history")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="exit when this process is gone (used by test fixtures)")
    p.add_argument("--log-level", default="WARNING")


def run(args: argparse.Namespace) -> int:
    from runtime.config import ConfigError, load_scenario
    from sim_backends.ur_emulator.controller import Controller, ControllerSettings
    from sim_backends.ur_emulator.server import EmulatorServer

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s emulator %(levelname)s %(message)s")
    try:
        cfg = load_scenario(args.scenario)
    except ConfigError as e:
        print(f"emulator: {e}", file=sys.stderr)
        return 2
    version = args.controller_version
    freq = args.frequency if args.frequency else (500.0 if version[0] > 3 else 125.0)
    try:
        settings = ControllerSettings(
            frequency_hz=freq, version=version, tcp_offset=tuple(args.tcp_offset),
            serial_number=args.serial_number, remote_control=not args.local_control,
            pstop_unlock_delay_s=args.pstop_unlock_delay_s,
            script_start_delay_s=args.script_start_delay_s, seed=args.seed, human=args.human,
            human_position_m=args.human_position, history_s=args.history_s)
        ctl = Controller(cfg, settings)
    except ValueError as e:
        print(f"emulator: {e}", file=sys.stderr)
        return 2
    server = EmulatorServer(ctl, host=args.host, control_port=args.control_port)
    try:
        server.start()
    except OSError as e:
        print(f"emulator: {e.strerror or e}", file=sys.stderr)
        return 3

    stop = threading.Event()

    def _on_signal(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    _die_with_parent(args.parent_pid)
    last_parent_check = [time.monotonic()]

    def should_stop() -> bool:
        if stop.is_set():
            return True
        if args.parent_pid is not None and time.monotonic() - last_parent_check[0] > 0.5:
            last_parent_check[0] = time.monotonic()
            if os.getppid() != args.parent_pid and not _alive(args.parent_pid):
                return True
        return False

    ready = {"host": args.host, "ports": server.ports, "pid": os.getpid(),
             "frequency_hz": freq, "version": list(version), "scenario": cfg.name,
             "monotonic_s": time.monotonic()}
    print("READY " + json.dumps(ready), flush=True)
    try:
        server.serve_forever(should_stop)
    finally:
        server.close()
    return 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _die_with_parent(parent_pid: int | None) -> None:
    """Linux: get SIGTERM when the parent dies (the fixture's last line of defence)."""
    if parent_pid is None or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _cmd_emulator(args: argparse.Namespace) -> int:
    return run(args)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "emulator", help="run the UR controller emulator (RTDE, dashboard, script port)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=_cmd_emulator)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_backends.ur_emulator",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run(p.parse_args(argv))
