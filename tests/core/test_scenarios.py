"""The packaged cells are what their files say: the busy operator of paper-real moves often
and mostly between the shared areas, around the robot's table; the calm one stays 30-60 s."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.config import load_scenario, scenario_names
from runtime.experiments.suite import SUITE
from sim_backends.human import SimHuman


def _operator(name: str, hours: float, seed: int = 0):
    """The simulated operator alone for ``hours`` of virtual time at 10 Hz: (operations as
    (area, start_s, end_s), positions (n, 3))."""
    cfg = load_scenario(name)
    h = SimHuman(cfg.human, np.random.default_rng(seed))
    ops, pos, t, dt = [], [], 0.0, 0.1
    for _ in range(int(hours * 3600 / dt)):
        t += dt
        h.step(t, dt)
        for ev in h.pop_events():
            if ops:
                ops[-1][2] = ev.t_s
            ops.append([ev.op, ev.t_s, None])
        pos.append(h.pos.copy())
    return cfg, [o for o in ops if o[2] is not None], np.array(pos)


def test_the_busy_operator_moves_often_and_mostly_between_the_shared_areas():
    cfg, ops, pos = _operator("paper-real", 2.0)
    dur = np.array([e - s for _, s, e in ops])
    # an operation (walk + work) of 6-15 s, median ~12 s, as the scenario file says: about one
    # place action, shorter than a robot task (15-18 s)
    assert 5.5 <= dur.min() and 7.0 <= np.percentile(dur, 10)
    assert np.percentile(dur, 90) <= 15.0 and dur.max() <= 16.0
    assert 10.5 <= np.median(dur) <= 13.0
    shared = {j for j, a in enumerate(cfg.human.areas) if a.shared}
    share = np.mean([a in shared for a, _, _ in ops])
    assert 0.78 <= share <= 0.88  # the stationary share of the documented habits: 0.83
    moves = [(a, b) for (a, _, _), (b, _, _) in zip(ops[:-1], ops[1:], strict=True)]
    between = np.mean([{a, b} == shared for a, b in moves])
    assert 0.6 <= between <= 0.74  # packing <-> inspection: 0.8 of the moves from either
    # around the back of the robot's table, never through it (keep-out 1.0 m, detour behind;
    # the path's midpoint noise lets a walk cut the table's corner, ~0.5 m from the base)
    r = np.linalg.norm(pos[:, :2], axis=1)
    assert r.min() > 0.4
    behind = pos[np.abs(pos[:, 1]) < 0.3]
    assert (behind[:, 0] < -0.3).all()


def test_the_calm_operator_stays_at_each_area_longer_than_a_task():
    _, ops, _ = _operator("paper-real-calm", 2.0)
    dur = np.array([e - s for _, s, e in ops])
    assert dur.min() >= 30.0 and dur.mean() > 40.0


def test_the_cyclic_operator_follows_the_cycle():
    cfg, ops, _ = _operator("cyclic-line", 1.0)
    n = len(cfg.human.areas)
    assert all(b == (a + 1) % n for (a, _, _), (b, _, _) in zip(ops[:-1], ops[1:], strict=True))
    assert cfg.safety.kind == "ssm" and len(cfg.robot.boxes) == 5


def test_the_suite_is_packaged():
    assert set(SUITE) <= set(scenario_names()) and len(SUITE) >= 4


@pytest.mark.parametrize("name", SUITE)
def test_suite_cells_are_within_reach(name):
    """Every box's approach point is within the UR5e's 0.85 m reach from the base."""
    cfg = load_scenario(name)
    for b in cfg.robot.boxes:
        p = np.array(b.position_m) + (0.0, 0.0, cfg.robot.approach_height_m)
        assert np.linalg.norm(p) <= 0.85, (b.name, p)
