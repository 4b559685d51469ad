"""The bounded exploration share: off by default, within its bound in every window of
decisions, boosted after a drift alarm, recorded in the decision record, replayed exactly."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from runtime.config import load_scenario
from runtime.controller.session import open_session
from runtime.controller.settings import StationConfig
from runtime.dataset import read_events
from runtime.learning.settings import LearningSettings
from runtime.scheduling.base import Decision
from runtime.scheduling.explore import Exploration

# a bound on hanging (the retraining processes and the trained model of the fixture take
# minutes on a loaded machine), not a speed check
pytestmark = pytest.mark.timeout(1200)


def _windows_ok(flags: list[bool], window: int, max_fraction: float) -> bool:
    a = np.asarray(flags, dtype=int)
    c = np.concatenate([[0], np.cumsum(a)])
    per = c[window:] - c[:-window] if len(a) >= window else c[-1:]
    return bool((per <= max_fraction * window + 1e-9).all())


def test_exploration_is_off_by_default_and_stays_within_its_bound():
    assert not Exploration().enabled and LearningSettings().explore_epsilon == 0.0
    d = Decision(2, np.array([0.1, 0.2, 0.9, 0.3]), {"rollouts": 5})
    off = Exploration()
    assert all(off.apply(d, [0, 1, 2, 3], 1.0) is d for _ in range(200))
    ex = Exploration(epsilon=1.0, max_fraction=0.2, seed=3)  # explore whenever allowed
    flags = []
    for k in range(1000):
        out = ex.apply(d, [0, 1, 2, 3], float(k))
        flags.append(out is not d)
        if out is not d:
            assert out.action in (0, 1, 3) and out.info["policy_box"] == 2
            assert out.info["explore"] == "epsilon" and out.info["rollouts"] == 5
            assert out.scores is d.scores
    assert _windows_ok(flags, 50, 0.2) and sum(flags) == ex.explored
    assert 150 <= sum(flags) <= 200 + 10  # as much as the bound allows, never more
    # one box available: nothing to explore
    assert Exploration(epsilon=1.0).apply(d, [2], 0.0) is d
    with pytest.raises(ValueError, match="max_fraction must be in"):
        Exploration(max_fraction=1.5)


def test_a_drift_alarm_boosts_exploration_for_a_while():
    ex = Exploration(epsilon=0.0, drift_epsilon=1.0, max_fraction=0.3, drift_min=1.0, seed=1)
    d = Decision(0)
    before = [ex.apply(d, [0, 1, 2], t) for t in np.arange(0, 100, 10.0)]
    assert all(o is d for o in before)
    ex.on_event({"kind": "model_drift", "t_s": 100.0})
    during = [ex.apply(d, [0, 1, 2], t) for t in np.arange(100, 160, 1.0)]
    assert any(o is not d for o in during)
    assert all(o.info["explore"] == "drift" for o in during if o is not d)
    assert _windows_ok([o is not d for o in before + during], 50, 0.3)
    after = [ex.apply(d, [0, 1, 2], t) for t in np.arange(161, 400, 1.0)]
    assert all(o is d for o in after)


def _session(tmp_path, name: str, learning: LearningSettings | None = None, **kw):
    cfg = load_scenario("paper-real")
    st = replace(StationConfig(), learning=learning or LearningSettings())
    return open_session(cfg, st, backend=kw.pop("backend", "sim"), mode="execute",
                        policy="reactive", out=tmp_path / name, seed=4, web=False,
                        keyboard=False, autostart=True, max_tasks=80, **kw)


def test_the_cell_explores_within_the_bound_records_it_and_replays_it(tmp_path):
    s = _session(tmp_path, "plain")
    try:
        s.run()
    finally:
        s.close()
    assert s.controller.explore is None  # off by default
    dec = [e for e in read_events(s.out) if e["kind"] == "decision"]
    assert len(dec) == 80 and not any("explore" in e for e in dec)

    lset = replace(LearningSettings(), explore_epsilon=0.5, explore_max_fraction=0.2)
    s = _session(tmp_path, "explore", lset, record_streams=tmp_path / "rec")
    try:
        s.run()
    finally:
        s.close()
    dec = [e for e in read_events(s.out) if e["kind"] == "decision"]
    flags = ["explore" in e for e in dec]
    assert len(dec) == 80 and 5 <= sum(flags) and _windows_ok(flags, 50, 0.2)
    for e in dec:
        if "explore" in e:
            assert e["explore"] == "epsilon" and e["policy_box"] != e["box"]
    snap = s.controller.snapshot(history=False)["exploration"]
    assert snap["explored"] == sum(flags) and snap["decisions"] == 80
    # the replay explores as the session did (the settings are in the recording)
    rep = _session(tmp_path, "rep", backend="replay", streams=tmp_path / "rec")
    try:
        rep.run()
    finally:
        rep.close()
    assert (tmp_path / "rep" / "samples.csv").read_text() == \
        (tmp_path / "explore" / "samples.csv").read_text()
