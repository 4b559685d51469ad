"""The generated reference (docs/gen_reference.py) lists every `hrc-cell` sub-command and
option, every key of the cell and station files, and every session channel: compared here
with the parsers, the config dataclasses and the schemas themselves (walked independently of
the generator), so that a command, an option or a key added without its page fails."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load_generator():
    spec = importlib.util.spec_from_file_location("gen_reference", ROOT / "docs" /
                                                  "gen_reference.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def pages() -> dict[str, str]:
    return _load_generator().pages()


# --------------------------------------------------------------------------- the command line


def _commands(parser: argparse.ArgumentParser, prefix: str = "hrc-cell"):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield f"{prefix} {name}", sub
                yield from _commands(sub, f"{prefix} {name}")


def _sections(cli_md: str) -> dict[str, str]:
    """The text under each command's heading."""
    parts = re.split(r"^#+ `(hrc-cell[^`]*)` \{#[^}]+\}\s*$", cli_md, flags=re.M)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def missing_cli(cli_md: str) -> list[str]:
    from runtime.cli import build_parser

    sections = _sections(cli_md)
    missing = []
    for full, sub in _commands(build_parser()):
        if full not in sections:
            missing.append(full)
            continue
        for a in sub._actions:
            if isinstance(a, argparse._HelpAction | argparse._SubParsersAction):
                continue
            names = a.option_strings or [a.dest]
            rows = re.findall(r"^\| ([^|]*) \|", sections[full], flags=re.M)
            for n in names:
                if not any(f"`{n}`" in r for r in rows):
                    missing.append(f"{full} {n}")
    return missing


def test_every_command_and_option_is_in_the_reference(pages) -> None:
    from runtime.cli import build_parser

    cmds = [c for c, _ in _commands(build_parser())]
    assert {"hrc-cell run", "hrc-cell replay", "hrc-cell models add",
            "hrc-cell calibrate verify", "hrc-cell camera track"} <= set(cmds)
    assert missing_cli(pages["cli.md"]) == []
    # every command is in the summary table too, linked to its section
    for c in cmds:
        assert f"[`{c}`](#{c.replace(' ', '-')})" in pages["cli.md"]


def test_a_missing_option_or_command_is_reported(pages) -> None:
    cli = pages["cli.md"]
    no_tasks = "\n".join(ln for ln in cli.splitlines() if not ln.startswith("| `--tasks`"))
    assert "hrc-cell run --tasks" in missing_cli(no_tasks)
    no_replay = re.sub(r"^#+ `hrc-cell replay` .*$", "", cli, flags=re.M)
    assert "hrc-cell replay" in missing_cli(no_replay)


# --------------------------------------------------------------------------- config files


def _parser_keys(path: Path) -> set[str]:
    """Every key a parser accepts: the string elements of the sets passed to
    ``unknown_keys(...)`` and of module-level ``KEYS`` sets."""
    tree = ast.parse(path.read_text())
    keys: set[str] = set()
    for node in ast.walk(tree):
        sets = []
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "unknown_keys" and node.args):
            sets.append(node.args[0])
        if (isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "KEYS"
                                                 for t in node.targets)):
            sets.append(node.value)
        for s in sets:
            if isinstance(s, ast.Set):
                keys |= {e.value for e in s.elts if isinstance(e, ast.Constant)}
    return keys


def _fields(cls) -> set[str]:
    out = set()
    for f in dataclasses.fields(cls):
        out.add(f.name)
    return out


def _listed(md: str) -> set[str]:
    """Keys in the tables' first column and the tables' own names."""
    keys = set(re.findall(r"^\| `([^`]+)` \|", md, flags=re.M))
    for t in re.findall(r"`\[\[?([a-z_.]+)\]?\]`", md):
        keys |= set(t.split("."))
    return keys


def test_every_key_of_the_cell_file_is_in_the_reference(pages) -> None:
    from runtime import config as c

    listed = _listed(pages["cell-file.md"])
    accepted = _parser_keys(ROOT / "runtime" / "config.py")
    assert {"dt_s", "boxes", "areas", "transitions", "levels", "horizon_s", "mc_budget_s"} \
        <= accepted
    assert accepted - listed == set()
    nested = {"source", "robot", "human", "safety", "learning", "scheduler", "boxes", "areas",
              "pick_position_m"}
    for cls in (c.CellConfig, c.RobotConfig, c.BoxConfig, c.HumanConfig, c.AreaConfig,
                c.SafetyConfig, c.LearningConfig, c.SchedulerConfig):
        assert _fields(cls) - nested - listed == set(), cls.__name__
    # the defaults are the code's
    learning = pages["cell-file.md"].split("## `[learning]`")[1].split("## ")[0]
    d = c.LearningConfig()
    assert f"| `horizon_s` | float | `{d.horizon_s}` |" in learning
    assert f"| `features` | str | `\"{d.features}\"` |" in learning


def test_every_key_of_the_station_file_is_in_the_reference(pages) -> None:
    from drivers.ur.config import URRobotConfig
    from runtime.controller import settings as s
    from runtime.learning.settings import LearningSettings

    md = pages["station-file.md"]
    listed = _listed(md)
    # the station's tables: StationConfig's dataclass fields, each parsed in its class's module
    tables = [type(f.default_factory()) for f in dataclasses.fields(s.StationConfig)
              if f.default_factory is not dataclasses.MISSING]
    tables = [t for t in tables if dataclasses.is_dataclass(t)]
    assert {s.ControllerSettings, s.HmiSettings, LearningSettings} <= set(tables)
    accepted = _parser_keys(ROOT / "runtime" / "controller" / "settings.py")
    for t in tables:
        accepted |= _parser_keys(Path(sys.modules[t.__module__].__file__))
    assert {"tick_s", "foxglove_port", "control_port", "nice", "trial_places"} <= accepted
    assert accepted - listed == set()
    for cls in tables:
        if cls in (s.ButtonSettings, s.RobotLinkSettings):
            continue
        assert _fields(cls) - listed == set(), cls.__name__
    assert _fields(s.ButtonSettings) - {"keys", "di"} - listed == set()
    assert "`[buttons.keys]`" in md and "`[buttons.di]`" in md
    # [robot] takes URRobotConfig's fields (drivers/ur/config.py from_mapping)
    assert _fields(URRobotConfig) - {"source"} - listed == set()
    controller = md.split("## `[controller]`")[1].split("## ")[0]
    assert f"| `model_check_ratio` | float | `{s.ControllerSettings().model_check_ratio}` |" \
        in controller
    assert "| `control_port` | int | `30100` |" in md


# --------------------------------------------------------------------------- channels


def test_every_channel_and_field_is_in_the_reference(pages) -> None:
    from drivers.streams import codec, schemas
    from drivers.streams.views import VIEW_TOPICS

    md = pages["channels.md"]
    for topic in VIEW_TOPICS:
        assert f"| `{topic}` |" in md
    for device, method in codec.CALLS:
        assert f"| `/calls/{device}.{method}` |" in md
    for topic, sch in (("/cell/state", schemas.STATE), ("/cell/decision", schemas.DECISION),
                       ("/cell/model_check", schemas.MODEL_CHECK), ("/cell/cpu", schemas.CPU)):
        section = md.split(f"### `{topic}`")[1].split("###")[0]
        for k in sch["properties"]:
            assert f"| `{k}` |" in section, (topic, k)
