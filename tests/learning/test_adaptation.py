"""The adaptation experiment's parts: the changes of the cell, the recovery and penalty
figures, and `hrc-cell adapt` end to end on a short shift."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime.cli import main
from runtime.config import load_scenario
from runtime.experiments.adaptation import ArmResult, changed_config, summarize

# a bound on hanging (the retraining processes and the trained model of the fixture take
# minutes on a loaded machine), not a speed check
pytestmark = pytest.mark.timeout(1200)


@pytest.mark.parametrize("scenario", ["paper-real", "paper-sim"])
def test_each_change_changes_what_it_says(scenario):
    cfg = load_scenario(scenario)
    thr = changed_config(cfg, "thresholds").safety
    assert thr.inflation == pytest.approx(1.5 * cfg.safety.inflation)
    areas = changed_config(cfg, "areas").human.areas
    for a, b in zip(cfg.human.areas, areas, strict=True):
        assert b.position_m == (a.position_m[0], -a.position_m[1], a.position_m[2])
        assert b.button == a.button  # the same operations, elsewhere
    box = changed_config(cfg, "box").robot
    p0, p1 = (np.array(b.position_m) for b in (cfg.robot.boxes[0], box.boxes[0]))
    pick = np.array(cfg.robot.pick_position_m)
    assert np.linalg.norm(p1[:2] - p0[:2]) == pytest.approx(0.25, abs=0.01)
    assert np.linalg.norm(p1[:2] - pick[:2]) == pytest.approx(np.linalg.norm(p0[:2] - pick[:2]),
                                                              abs=1e-3)
    mu = np.array([a.position_m for a in cfg.human.areas])[:, :2]
    assert np.linalg.norm(mu - p1[:2], axis=1).min() < np.linalg.norm(mu - p0[:2], axis=1).min()
    assert box.boxes[1:] == cfg.robot.boxes[1:]
    hab = changed_config(cfg, "habits").human
    assert [a.dwell_s for a in hab.areas] == [(0.5 * a.dwell_s[0], 0.5 * a.dwell_s[1])
                                              for a in cfg.human.areas]
    n = len(hab.areas)
    assert np.array_equal(hab.transitions, np.roll(np.eye(n), 1, axis=1))
    with pytest.raises(ValueError, match="unknown change 'bogus'"):
        changed_config(cfg, "bogus")


def test_recovery_is_when_the_ratio_to_the_oracle_is_back_and_stays():
    # tasks every 20 s; the oracle takes 10 s; the adapting cell 11 s before the change at
    # 60 min, 20 s until minute 80, then 11 s again; the frozen one 20 s from the change on
    t = np.arange(20.0, 150 * 60 + 1, 20.0)
    oracle = ArmResult("oracle", [(x, 10.0) for x in t])
    adapting = ArmResult("adapting", [(x, 20.0 if 3600 < x <= 4800 else 11.0) for x in t])
    frozen = ArmResult("frozen", [(x, 20.0 if x > 3600 else 11.0) for x in t])
    s = summarize({"frozen": frozen, "adapting": adapting, "oracle": oracle}, 60.0, 150.0, 10.0)
    assert s["adapting"]["pre_ratio_to_oracle"] == pytest.approx(1.1)
    # back within 5 % once the 10 min window holds no task of the bad 20 minutes
    assert s["recovery_min"] == pytest.approx(30.0)
    assert s["frozen_penalty_pct"] == pytest.approx(100.0)
    # the hour after: 20 min at 20 s, 40 min at 11 s a task, against 10 s
    assert s["adapted_penalty_pct"] == pytest.approx(100 * ((20 * 20 + 40 * 11) / 60 / 10 - 1),
                                                     abs=0.5)
    assert s["frozen_excess_pct"] == pytest.approx(90.0)
    never = summarize({"frozen": frozen, "adapting": frozen, "oracle": oracle}, 60.0, 150.0,
                      10.0)
    assert never["recovery_min"] is None
    steady = ArmResult("adapting", [(x, 11.0) for x in t])  # the change costs it nothing
    same = summarize({"frozen": frozen, "adapting": steady, "oracle": oracle}, 60.0, 150.0, 10.0)
    assert same["recovery_min"] == 0.0 and same["adapted_excess_pct"] == pytest.approx(0.0)
    # the informed oracle (knows the cell, not the future) at 10.5 s from the change on: its
    # own penalty, and the others' against it
    informed = ArmResult("informed", [(x, 10.5 if x > 3600 else 10.0) for x in t])
    inf = summarize({"frozen": frozen, "adapting": steady, "oracle": oracle,
                     "informed": informed}, 60.0, 150.0, 10.0)
    assert inf["informed_penalty_pct"] == pytest.approx(5.0)
    assert inf["frozen_vs_informed_pct"] == pytest.approx(100 * (20.0 / 10.5 - 1), abs=0.01)
    assert inf["adapted_vs_informed_pct"] == pytest.approx(100 * (11.0 / 10.5 - 1), abs=0.01)
    assert inf["frozen_penalty_pct"] == s["frozen_penalty_pct"]  # the oracle's figures stay


def test_the_adapt_command_on_a_short_shift(tmp_path, cell_model, capsys):
    model, _, _ = cell_model
    code = main(["adapt", "--scenario", "paper-real", "--change", "thresholds",
                 "--change-at-min", "4", "--minutes", "8", "--model", str(model),
                 "--out", str(tmp_path)])
    assert code == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    doc = json.loads((tmp_path / "adapt-thresholds.json").read_text())
    assert (tmp_path / "adapt-thresholds.png").stat().st_size > 10_000
    assert set(doc["arms"]) == {"frozen", "adapting", "oracle"}
    for arm in doc["arms"].values():
        assert arm["tasks"] > 15
    assert line["frozen_penalty_pct"] == doc["summary"]["frozen_penalty_pct"]
    # the oracle slows down with the inflated distances too: the change was applied
    assert doc["summary"]["oracle"]["exec_time_s_post_hour"] > \
        doc["summary"]["oracle"]["exec_time_s_pre"]
    # the frozen and oracle runs are reused for the same shift
    assert main(["adapt", "--scenario", "paper-real", "--change", "thresholds",
                 "--change-at-min", "4", "--minutes", "8", "--model", str(model),
                 "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "frozen: reusing" in err and "oracle: reusing" in err
    assert main(["adapt", "--change", "bogus", "--model", str(model),
                 "--out", str(tmp_path)]) == 2
    assert "unknown change 'bogus'" in capsys.readouterr().err


def test_the_informed_oracle_knows_the_cell_not_the_future():
    """`adapt --informed K`: each box tried on K forks whose operator draws a new future; the
    clairvoyant oracle on the fork's own future. Neither touches the live world."""
    from types import SimpleNamespace

    from runtime.experiments.adaptation import _oracle
    from runtime.tasks import CellGeometry
    from sim_backends.cell import SimCell

    cfg = load_scenario("paper-real")
    sim = SimCell(cfg, seed=3, joint_model=False)
    session = SimpleNamespace(backend=SimpleNamespace(sim=sim), cfg=cfg,
                              controller=SimpleNamespace(geo=CellGeometry(cfg.robot)))
    seer, one_a, one_b = (_oracle(session).simulate, _oracle(session, 1, 11).simulate,
                          _oracle(session, 1, 12).simulate)
    informed = _oracle(session, 3, 11).simulate
    boxes = range(len(cfg.robot.boxes))
    differ = 0
    for _ in range(12):
        for _ in range(150):  # 3 s of the operator between decisions
            sim.step()
        t, pos, state = sim.t_s, sim.human.pos.copy(), sim.human_rng.bit_generator.state
        for b in boxes:
            assert seer(b) == seer(b)  # the fork's own future, every time
            assert one_a(b) == one_a(b)  # seeded: the same futures for the same decision
            differ += one_a(b) != one_b(b)  # another operator's future, another time
        x = [informed(b) for b in boxes]
        assert all(v > 0 for v in x)
        # the live world is where it was: forks only
        assert sim.t_s == t and np.array_equal(sim.human.pos, pos)
        assert sim.human_rng.bit_generator.state == state
    assert differ > 0  # the futures drawn are not the fork's own
