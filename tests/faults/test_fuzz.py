"""Fuzzed inputs (Hypothesis, derandomized, modest example counts): the cell and station
TOML, the calibration file, model.json, a data set's files and a session's MCAP, mutated
(truncated, bits flipped, lines and records reordered, fields of other types). Each ends in
a valid object or in the project's own error saying ``<file>: <field>: ...``; a raw exception
fails the test. bench/faults.py runs the same checks on 10,000 cases and more."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.faults.fuzzing import (  # noqa: E402
    TARGETS,
    RawException,
    check_cell,
    make_bases,
    own_error,
    strategies,
)

EXAMPLES = {"cell": 60, "station": 60, "calibration": 60, "model": 40, "meta": 50,
            "samples": 60, "events": 50, "session": 60}


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return make_bases(tmp_path_factory.mktemp("fuzz"))


@pytest.mark.parametrize("target", TARGETS)
def test_a_mutated_file_loads_or_says_which_file_and_field(bases, target):
    strategy, check = strategies(bases)[target]
    seen = []

    @settings(max_examples=EXAMPLES[target], derandomize=True, deadline=None,
              database=None, suppress_health_check=list(HealthCheck))
    @given(strategy)
    def run(data: bytes) -> None:
        seen.append(data)
        check(bases, data)

    run()
    assert len(seen) >= EXAMPLES[target] // 2  # the cases were run, not filtered away
    assert len(set(seen)) >= len(seen) // 3  # and differ


def test_the_check_tells_a_raw_exception_from_the_projects_error(bases, tmp_path):
    from runtime.config import ConfigError

    p = tmp_path / "cell.toml"
    own_error(ConfigError(str(p), "robot.boxes", "bad"), (ConfigError,), p)
    with pytest.raises(RawException, match="raw KeyError"):
        own_error(KeyError("x"), (ConfigError,), p)
    with pytest.raises(RawException, match="does not say"):
        own_error(ConfigError("elsewhere.toml", "k", "bad"), (ConfigError,), p)
    check_cell(bases, bases.cell)  # the valid file loads
    check_cell(bases, b"\xff\xfe")  # not UTF-8: the project's error


def test_what_the_long_fuzz_run_found_stays_fixed(tmp_path):
    """bench/faults.py (seed 29) found a station whose robot's tcp_offset is not a list
    ending in a raw TypeError."""
    from drivers.ur.config import URConfigError
    from runtime.controller.settings import load_station

    p = tmp_path / "station.toml"
    p.write_text('[robot]\nhost = "192.168.1.10"\ntcp_offset = true\n')
    with pytest.raises(URConfigError) as ei:
        load_station(p)
    own_error(ei.value, (URConfigError,), p)
    assert "robot.tcp_offset" in str(ei.value)
