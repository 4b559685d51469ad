"""`hrc-cell replay SESSION` writes its dataset under runs/ (as `hrc-cell run` does), never
into the session's directory: the session in tests/data stays as it is."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / "data" / "session-emulator-camera"


def _listing(d: Path) -> dict[str, int]:
    return {str(p.relative_to(d)): p.stat().st_size for p in sorted(d.rglob("*"))}


def test_a_strict_replay_writes_under_runs_not_into_the_session(tmp_path: Path) -> None:
    before = _listing(DATA)
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "replay", str(DATA)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert _listing(DATA) == before
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1 and runs[0].name.startswith("fast-cell-replay-")
    assert f"replay dataset: {Path('runs') / runs[0].name}" in r.stderr
    rec = (DATA / "live" / "samples.csv").read_text()
    assert (runs[0] / "samples.csv").read_text() == rec  # the same samples as recorded
