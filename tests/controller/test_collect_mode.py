"""The cell controller's collect mode with the station's collect policy and exploration share
(``[learning] collect_policy``, ``explore_epsilon``): each decision recorded with the fields a
simulated collection records (available boxes, probabilities in force, the state) so that
off-policy evaluation reads it, and a stream replay reproduces those records."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from runtime.config import load_scenario
from runtime.controller.session import SessionError, open_session
from runtime.controller.settings import StationConfig
from runtime.dataset import read_events
from runtime.learning.settings import LearningSettings
from runtime.ope import estimate, load_decisions
from runtime.scheduling import make_policy

pytestmark = pytest.mark.timeout(900)

TASKS = 12


def _run(tmp_path, name: str, station: StationConfig, **kw) -> list[dict]:
    cfg = load_scenario("paper-real")
    s = open_session(cfg, station, backend=kw.pop("backend", "sim"), mode="collect",
                     out=tmp_path / name, seed=3, web=False, keyboard=False, autostart=True,
                     max_tasks=TASKS, **kw)
    try:
        s.run()
    finally:
        s.close()
    return read_events(tmp_path / name)


def test_collect_mode_records_the_decisions_and_replays_them(tmp_path):
    lset = replace(LearningSettings(), collect_policy="reactive", explore_epsilon=0.3,
                   explore_max_fraction=0.3)
    st = replace(StationConfig(), learning=lset)
    ev = _run(tmp_path, "live", st, record_streams=tmp_path / "rec")
    dec = [e for e in ev if e["kind"] == "decision"]
    assert len(dec) == TASKS
    cfg = load_scenario("paper-real")
    log = load_decisions(tmp_path / "live")
    assert len(log) == TASKS
    from runtime.tasks import CellGeometry

    geo = CellGeometry(cfg.robot)
    reactive = make_policy("reactive", cfg)
    for e, d in zip(dec, log, strict=True):
        assert e["policy"] == "reactive" and sum(e["probabilities"]) == pytest.approx(1.0)
        eps = e["explore_epsilon"]
        assert eps in (0.0, 0.3)
        policy_box = e.get("policy_box", e["box"])
        assert d.propensity(policy_box) == pytest.approx(1 - eps, abs=1e-5)
        assert set(e["state"]) == {"x_r", "x_h", "h_op", "h_op_elapsed_s", "v_h", "fill",
                                   "capacity"}
        if d.x_h is not None:  # the recorded state reproduces the policy's choice
            assert reactive.select(d.context(geo.boxes, geo.pick)).action == policy_box
        assert d.place_s > 0 and d.pick_s > 0
    assert any(e["explore_epsilon"] == 0.3 for e in dec)
    # an estimate from the controller's own log (one run: blocks as clusters)
    res = estimate(log, "reactive", method="ips", cfg=cfg)
    assert np.isfinite(res.exec_time_s) and res.clusters >= 2
    # the replay records the same decisions (the wall-clock time of the policy aside)
    rep = _run(tmp_path, "rep", StationConfig(), backend="replay", streams=tmp_path / "rec",
               policy="reactive")
    strip = [{k: v for k, v in e.items() if k != "policy_wall_s"} for e in dec]
    assert strip == [{k: v for k, v in e.items() if k != "policy_wall_s"}
                     for e in rep if e["kind"] == "decision"]


def test_collect_mode_takes_only_a_policy_that_needs_no_model(tmp_path):
    with pytest.raises(SessionError, match="needs no model"):
        _run(tmp_path, "bad", StationConfig(), policy="greedy")


def test_a_heuristic_collects_with_the_default_exploration_share(tmp_path):
    """collect_policy a heuristic and explore_epsilon 0: [learning] collect_explore (0.1) is
    the share in force, recorded with every decision; 0 turns it off."""
    st = replace(StationConfig(), learning=replace(LearningSettings(),
                                                   collect_policy="nearest-reactive"))
    dec = [e for e in _run(tmp_path, "default", st) if e["kind"] == "decision"]
    assert len(dec) == TASKS and {e["explore_epsilon"] for e in dec} == {0.1}
    for e in dec:
        p = dict(zip(e["available"], e["probabilities"], strict=True))
        assert p[e.get("policy_box", e["box"])] == pytest.approx(0.9, abs=1e-5)
    off = replace(StationConfig(), learning=replace(LearningSettings(),
                                                    collect_policy="nearest-reactive",
                                                    collect_explore=0.0))
    dec = [e for e in _run(tmp_path, "off", off) if e["kind"] == "decision"]
    assert {e["explore_epsilon"] for e in dec} == {0.0}
    assert all(max(e["probabilities"]) == pytest.approx(1.0) for e in dec)
