"""The getting-started page's commands work: the shell blocks marked ``<!-- test -->`` in
docs/getting-started.md are run in order, as written, in a scratch directory (only the web
page's and the Foxglove server's ports 8765 / 8766 are replaced by free ones, so that the test
can run beside a cell). A command on the page that fails fails this test."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "getting-started.md"
MARK = "<!-- test -->"


def marked_blocks(text: str) -> list[list[str]]:
    """The commands of each fenced block right after a ``<!-- test -->`` line (a trailing
    backslash joins a command's lines)."""
    blocks = []
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.strip() != MARK:
            continue
        assert lines[i + 1].startswith("```"), f"{PAGE}:{i + 2}: a fenced block must follow"
        cmds, cur = [], ""
        for body in lines[i + 2:]:
            if body.startswith("```"):
                break
            cur += body.rstrip()
            if cur.endswith("\\"):
                cur = cur[:-1] + " "
                continue
            if cur.strip() and not cur.lstrip().startswith("#"):
                cmds.append(" ".join(cur.split()))
            cur = ""
        blocks.append(cmds)
    return blocks


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_marked_blocks_are_found() -> None:
    text = "a\n<!-- test -->\n```bash\nhrc-cell x --a 1 \\\n    --b 2\n# note\nhrc-cell y\n```\n" \
           "```bash\nnot tested\n```\n"
    assert marked_blocks(text) == [["hrc-cell x --a 1 --b 2", "hrc-cell y"]]


@pytest.mark.slow
# ten commands, two of them a cell in real time: the suite's 300 s guard against a hang is
# for one step, and this is the whole page (each command has its own guard below)
@pytest.mark.timeout(3600)
def test_the_getting_started_commands_run(tmp_path: Path) -> None:
    blocks = marked_blocks(PAGE.read_text())
    cmds = [c for b in blocks for c in b]
    assert len(blocks) >= 4 and any(c.startswith("hrc-cell run ") for c in cmds)
    assert all(c.startswith("hrc-cell ") for c in cmds), cmds
    web, fox = str(_free_port()), str(_free_port())
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}"
                                 f"{os.environ.get('PATH', '')}"}
    for cmd in cmds:
        cmd = re.sub(r"\b8765\b", web, re.sub(r"\b8766\b", fox, cmd))
        r = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=900)
        assert r.returncode == 0, f"{cmd}\n{r.stderr[-3000:]}"
        if cmd.startswith("hrc-cell run ") and "--no-web" not in cmd:
            assert f"web page: http://127.0.0.1:{web}" in r.stderr
            assert f"foxglove: ws://127.0.0.1:{fox}" in r.stderr
    # what the page says the commands leave behind
    runs = tmp_path / "runs"
    assert (runs / "first-session" / "session.mcap").is_file()
    assert len(list(runs.glob("paper-real-replay-*/samples.csv"))) == 1
    assert len(list(runs.glob("paper-real-2*/samples.csv"))) == 2  # the two emulator runs
    assert (runs / "model" / "model.json").is_file()
    doc = json.loads((runs / "evaluation.json").read_text())
    assert set(doc["policies"]) == {"random", "reactive", "greedy"}
