"""Collections record each decision (runtime/collect.py): the available boxes, the chosen one,
the probability of every available box under the collecting policy with its exploration share
in force, and the state, from which the policy's own choice is reproduced; then the task's
pick and place. A random collection's probabilities are uniform over the available boxes."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.collect import collect
from runtime.config import load_scenario
from runtime.dataset import load_dataset, read_events
from runtime.ope import load_decisions
from runtime.scheduling import make_policy
from runtime.tasks import CellGeometry


def _windows(flags: list[bool], window: int = 50) -> np.ndarray:
    c = np.concatenate([[0], np.cumsum(np.asarray(flags, dtype=int))])
    return c[window:] - c[:-window] if len(flags) >= window else c[-1:]


def test_a_reactive_collection_with_exploration_records_what_ope_needs(tmp_path):
    cfg = load_scenario("paper-real")
    n = collect(cfg, 60, tmp_path, seed=5, progress=False, policy="reactive", explore=0.2,
                explore_max_fraction=0.2)
    assert n == len(load_dataset(tmp_path))
    ev = read_events(tmp_path)
    dec = [e for e in ev if e["kind"] == "decision"]
    ends = [e for e in ev if e["kind"] == "task_end"]
    assert len(dec) == len(ends) > 150
    geo = CellGeometry(cfg.robot)
    reactive = make_policy("reactive", cfg)
    explored = []
    bound_reached = 0
    for e in dec:
        avail, probs = e["available"], e["probabilities"]
        assert len(probs) == len(avail) and sum(probs) == pytest.approx(1.0, abs=1e-5)
        assert e["policy"] == "reactive" and e["box"] in avail
        eps = e["explore_epsilon"]
        assert eps in (0.0, 0.2)  # the share, or 0 where the window's bound was reached
        bound_reached += eps == 0.0
        was = "explore" in e
        explored.append(was)
        policy_box = e["policy_box"] if was else e["box"]
        # the probabilities are those in force: 1 - eps for the policy's box, eps / 3 others
        for a, p in zip(avail, probs, strict=True):
            assert p == pytest.approx(1 - eps if a == policy_box else eps / 3, abs=1e-5)
        if eps == 0.0:
            assert not was
        # the state recorded reproduces the policy's own choice
        st = e["state"]
        if st["x_h"] is not None:
            from runtime.scheduling.base import BoxState, DecisionContext

            ctx = DecisionContext(
                t_s=e["t_s"], x_r=np.array(st["x_r"]), x_h=np.array(st["x_h"]),
                h_op=st["h_op"], boxes=BoxState(np.array(st["capacity"]), 1,
                                                np.array(st["fill"])),
                action_goals=geo.boxes, pick_m=geo.pick)
            assert reactive.select(ctx).action == policy_box
    # the explored share stays under its bound in every window of 50 decisions
    assert 0 < sum(explored) and (_windows(explored) <= 10).all()
    assert sum(explored) / len(explored) <= 0.2 and bound_reached > 0
    for d, t in zip(dec, ends, strict=True):
        assert (d["run"], d["task"], d["box"]) == (t["run"], t["task"], t["box"])
        assert t["place_s"] == pytest.approx(t["exec_time_s"] - t["pick_s"], abs=2e-3)
    log = load_decisions(tmp_path)
    assert len(log) == len(dec) and log[0].propensity(log[0].box) > 0
    # where the window was full only reactive's box could be logged: another target's
    # estimate says it rests on the other decisions
    from runtime.ope import estimate

    res = estimate(log, "nearest-reactive", method="ips", cfg=cfg)
    assert res.support < 1.0 and any("could not choose" in n for n in res.notes)
    assert estimate(log, "reactive", method="ips", cfg=cfg).support == 1.0


def test_a_random_collection_of_variant_2_is_uniform_over_the_boxes_left(tmp_path):
    cfg = load_scenario("paper-real").with_variant(2)
    collect(cfg, 15, tmp_path, seed=2, progress=False)
    dec = [e for e in read_events(tmp_path) if e["kind"] == "decision"]
    sizes = {len(e["available"]) for e in dec}
    assert len(sizes) > 1  # the box set shrinks
    for e in dec:
        k = len(e["available"])
        assert e["probabilities"] == pytest.approx([1.0 / k] * k)
        cap, fill = np.array(e["state"]["capacity"]), np.array(e["state"]["fill"])
        assert e["available"] == np.flatnonzero(fill < cap).tolist()
        assert e["explore_epsilon"] == 0.0


def test_collect_refuses_what_it_cannot_collect_with(tmp_path):
    cfg = load_scenario("paper-real")
    with pytest.raises(ValueError, match="needs a model"):
        collect(cfg, 1, tmp_path / "a", policy="greedy", progress=False)
    with pytest.raises(ValueError, match="oracle"):
        collect(cfg, 1, tmp_path / "b", policy="oracle", progress=False)
    with pytest.raises(ValueError, match=r"explore must be in \[0, 1\]"):
        collect(cfg, 1, tmp_path / "c", explore=1.5, progress=False)
