"""The station's [learning] table: what a retraining job is given, and a bad value named."""

from __future__ import annotations

import pytest

from runtime.config import ConfigError
from runtime.controller.settings import parse_station


def test_older_goals_reach_the_job_and_a_bad_value_is_named() -> None:
    st = parse_station({"learning": {"older_goals": "own"}}, "station.toml")
    assert st.learning.older_goals == "own"
    assert st.learning.job_fields()["older_goals"] == "own"
    assert parse_station({}, "station.toml").learning.job_fields()["older_goals"] == "recent"
    with pytest.raises(ConfigError, match=r"station\.toml: learning\.older_goals: expected one "
                                          r"of own, recent; got 'theirs'"):
        parse_station({"learning": {"older_goals": "theirs"}}, "station.toml")
