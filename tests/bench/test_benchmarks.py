"""Every benchmark runs end to end on its smoke setting, so that none rots unnoticed.

The convention every ``bench/*.py`` follows (this test finds them by glob: a new benchmark that
does not follow it fails here):

- it accepts ``--smoke``: a tiny setting, seconds not minutes, chosen by counts (minutes of
  data, epochs, runs, tasks, frames, moves), that goes through its real code path end to end
  (the emulator process and the real ur_rtde client, the real MediaPipe model; a model it
  needs trained here, tiny: never a stored or hard-coded result), writes only under the
  working directory or a temporary one, and still prints its JSON object as the last line of
  stdout;
- it declares, at module level, ``SMOKE_KEYS``: a tuple of the keys that JSON promises (its
  figures, units in their names; ``"a.b"`` for a key inside an object), as a literal.

Run here as ``.venv/bin/python bench/X.py --smoke`` in a temporary working directory: exit 0,
the last stdout line a JSON object with every key of ``SMOKE_KEYS``. The figures of a smoke
run mean nothing (and are not checked): it is the code path that is tested.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCHES = sorted((ROOT / "bench").glob("*.py"))
PY = ROOT / ".venv" / "bin" / "python"


def smoke_keys(path: Path) -> tuple[str, ...]:
    """The benchmark's module-level ``SMOKE_KEYS`` literal (read from its source, not run)."""
    for node in ast.parse(path.read_text(), str(path)).body:
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == "SMOKE_KEYS" for t in targets):
            keys = ast.literal_eval(node.value)
            assert isinstance(keys, (tuple, list)) and keys and all(
                isinstance(k, str) for k in keys), f"{path}: SMOKE_KEYS must be a literal " \
                "tuple of key names"
            return tuple(keys)
    pytest.fail(f"{path.relative_to(ROOT)}: no module-level SMOKE_KEYS; every benchmark "
                "accepts --smoke and declares the JSON keys it promises (see "
                "tests/bench/test_benchmarks.py)")


def lookup(doc: dict, key: str) -> bool:
    cur = doc
    for part in key.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return False
        cur = cur[part]
    return True


def test_there_are_benchmarks():
    assert len(BENCHES) >= 10, BENCHES


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("bench", BENCHES, ids=[p.name for p in BENCHES])
def test_benchmark_smoke(bench: Path, tmp_path: Path):
    keys = smoke_keys(bench)
    py = PY if PY.exists() else Path(sys.executable)
    # (TMPDIR stays the system's: Ray's sockets under a pytest path exceed AF_UNIX's 107 bytes)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    # a bound on a stuck run, generous for a loaded machine; not a figure
    r = subprocess.run([str(py), str(bench), "--smoke"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=1500)
    name = bench.relative_to(ROOT)
    assert r.returncode == 0, (f"{name} --smoke exited {r.returncode}\n--- stderr (end):\n"
                               f"{r.stderr[-3000:]}\n--- stdout (end):\n{r.stdout[-1500:]}")
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert lines, f"{name} --smoke printed nothing"
    try:
        doc = json.loads(lines[-1])
    except json.JSONDecodeError as e:
        pytest.fail(f"{name} --smoke: the last stdout line is not JSON ({e}): {lines[-1][:300]}")
    assert isinstance(doc, dict), f"{name} --smoke: the last line is {type(doc).__name__}"
    missing = [k for k in keys if not lookup(doc, k)]
    assert not missing, f"{name} --smoke: JSON without {missing}; it has {sorted(doc)}"
