"""The `hrc-cell` command line.

Sub-commands live next to what they drive; each module in ``COMMAND_MODULES`` has a
``register(subparsers)`` function that adds its commands. Heavy imports (torch, mediapipe,
pyrealsense2) happen inside the command functions, so `hrc-cell --help` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES: tuple[str, ...] = (
    "runtime.cli.commands",
    "runtime.cli.models",
    "runtime.cli.run",
    "runtime.cli.replay",
    "runtime.cli.trial",
    "calibration.cli",
    "sim_backends.ur_emulator.cli",
    "drivers.realsense.cli",
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hrc-cell",
        description="Safety-aware task scheduling for a human-robot collaborative cell.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
