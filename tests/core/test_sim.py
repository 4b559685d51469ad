"""The simulated cell: safety functions, robot speed law, human model, forking."""

import numpy as np
import pytest

from drivers.base import MotionState
from runtime.config import load_scenario
from runtime.tasks import CellGeometry, Sequencer
from sim_backends.cell import SimCell
from sim_backends.safety import SpeedSeparationSafety, StaircaseSafety


def test_staircase_matches_paper():
    f = StaircaseSafety([0, 0.25, 0.5, 0.75, 1.0], [0.6, 0.8, 1.2, 1.6])
    d = np.array([0.0, 0.59, 0.6, 0.79, 0.8, 1.19, 1.2, 1.59, 1.6, 5.0])
    assert list(f.of_distances(d)) == [0, 0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1.0, 1.0]
    assert [f.of_distance(float(x)) for x in d] == list(f.of_distances(d))
    g = StaircaseSafety([0, 0.25, 0.5, 0.75, 1.0], [0.6, 0.8, 1.2, 1.6], inflation=1.2)
    assert g.of_distance(0.7) == 0.0 and g.of_distance(1.92) == 1.0


def test_ssm_is_continuous_and_monotone():
    f = SpeedSeparationSafety(0.5, 1.8, reaction_time_s=0.3)
    d = np.linspace(0, 3, 301)
    s = f.of_distances(d)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    assert len(np.unique(s)) > 50
    assert f.of_distance(1.0, human_speed_mps=1.0) < f.of_distance(1.0)


def _park_human(cell, pos):
    """Put the simulated operator at ``pos`` and keep them there (no jitter, no next task)."""
    cell.human.pos = np.array(pos, dtype=float)
    cell.human.goal = cell.human.pos.copy()
    cell.human.walking = False
    cell.human.work_end_s = 1e9
    cell.human.cfg = cell.human.cfg.__class__(**{**cell.human.cfg.__dict__, "jitter_m": 0.0})


def test_robot_moves_at_speed_times_s():
    cfg = load_scenario("paper-real-calm")
    cell = SimCell(cfg, seed=0)
    cell.robot.connect()
    cell.human.hidden = False
    _park_human(cell, [-5.0, 0.0, 0.25])  # far away: s = 1
    start = cell.robot.pos.copy()
    target = start + np.array([0.0, 0.34, 0.0])
    cell.robot.move_l(list(target) + [3.14, 0, 0], 0.17, 1.0)
    while cell.robot.motion_status().state is MotionState.MOVING:
        cell.step()
    assert cell.t_s == pytest.approx(0.34 / 0.17, abs=cell.dt_s)
    np.testing.assert_allclose(cell.robot.pos, target)
    # now at s = 0.5: twice as long
    cell2 = SimCell(cfg, seed=0)
    _park_human(cell2, cell2.robot.pos + np.array([1.0, 0.0, 0.0]))  # 1 m: s = 0.5
    cell2.robot.move_l(list(cell2.robot.pos + np.array([0.0, 0.0, -0.05])) + [3.14, 0, 0],
                       0.17, 1.0)
    n = 0
    while cell2.robot.motion_status().state is MotionState.MOVING:
        cell2.step()
        n += 1
    assert cell2.s == 0.5
    assert n * cell2.dt_s == pytest.approx(2 * 0.05 / 0.17, abs=cell2.dt_s)


def test_protective_stop_holds_the_robot():
    cfg = load_scenario("paper-real-calm")
    cell = SimCell(cfg, seed=1)
    cell.robot.move_l(list(cell.robot.pos + np.array([0.0, 0.3, 0.0])) + [3.14, 0, 0], 0.17, 1)
    cell.step()
    cell.robot.protective_stop = True
    p = cell.robot.pos.copy()
    for _ in range(20):
        cell.step()
    np.testing.assert_allclose(cell.robot.pos, p)
    assert cell.robot.read_latest().speed_scaling == 0.0


def test_human_presses_button_when_starting_an_operation():
    cfg = load_scenario("paper-real-calm")
    cell = SimCell(cfg, seed=3)
    cell.buttons.connect()
    presses = []
    for _ in range(3000):
        cell.step()
        presses += cell.buttons.poll()
    names = {a.button for a in cfg.human.areas}
    assert len(presses) >= 3 and all(p.button in names for p in presses)
    # uniform-other: never the same operation twice in a row
    assert all(a.button != b.button for a, b in zip(presses, presses[1:], strict=False))


def test_fork_has_the_same_future():
    cfg = load_scenario("paper-real-calm")
    cell = SimCell(cfg, seed=4)
    for _ in range(100):
        cell.step()
    a, b = cell, cell.fork()
    for _ in range(500):
        a.step()
        b.step()
    np.testing.assert_allclose(a.human.pos, b.human.pos)
    assert a.s == b.s


def test_task_sequence_nominal_duration():
    """With the human far away, a pick + place takes its nominal time."""
    cfg = load_scenario("paper-real-calm")
    cell = SimCell(cfg, seed=0)
    _park_human(cell, [-9.0, 0.0, 0.25])
    geo = CellGeometry(cfg.robot)
    seq = Sequencer(cell.robot, cfg.robot.speed_mps, cfg.robot.accel_mps2)
    seq.start(geo.pick_steps() + geo.place_steps(0), cell.t_s)
    while not seq.tick(cell.t_s):
        cell.step()
    r = cfg.robot
    h = r.approach_height_m
    transit = np.linalg.norm(np.subtract(r.boxes[0].position_m, r.pick_position_m))
    nominal = (4 * h + 2 * transit) / r.speed_mps + r.grip_dwell_s + r.pick_feed_s \
        + r.release_dwell_s
    assert cell.t_s == pytest.approx(nominal, abs=8 * cell.dt_s)
