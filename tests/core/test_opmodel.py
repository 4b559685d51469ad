"""The operation model learned from the buttons (runtime/learning/opmodel.py) and the Monte
Carlo planner that draws the operator's future from it (monte-carlo-ops)."""

import json

import numpy as np
import pytest

from runtime.dataset import DatasetWriter, load_dataset
from runtime.learning.model import ModelError, SlowdownModel
from runtime.learning.opmodel import OperationModel
from runtime.scheduling import make_policy
from runtime.scheduling.base import BoxState, DecisionContext, GoalTable
from runtime.scheduling.learned import MonteCarloPolicy

PICK = np.array([0.6, 0.0, 0.05])
GOALS = np.array([[0.25, 0.6, 0.05], [0.75, 0.69, 0.05], [0.75, -0.69, 0.05]])


def _record(tmp_path, ops_script, task_s=10.0):
    """A recording where the operator runs ``ops_script`` [(op, duration_s), ...] and the robot
    alternates pick point / box every task_s / 2."""
    w = DatasetWriter(tmp_path / "d", "unit", 0.1, ["a", "b", "c"], ["B0", "B1", "B2"])
    w.new_run()
    t = 0.0
    for op, dur in ops_script:
        for _ in range(round(dur / 0.1)):
            half = int(t // (task_s / 2))
            g_r = PICK if half % 2 else GOALS[(half // 2) % 3]
            w.sample(t, PICK, np.array([1.0, 1.0, 0.2]), g_r, op, 1.0)
            t = round(t + 0.1, 6)
    w.close()
    return load_dataset(tmp_path / "d")


def test_durations_transitions_and_task_time_from_a_recording(tmp_path):
    script = [(0, 7.0)] + [(1, 20.0), (2, 30.0), (0, 40.0)] * 4 + [(1, 5.0)]
    m = OperationModel.from_dataset(_record(tmp_path, script))
    # the first operation (started before the recording) and the last (cut off) do not count
    assert np.allclose(m.durations_s[1], 20.0, atol=0.11) and len(m.durations_s[1]) == 4
    assert np.allclose(m.durations_s[2], 30.0, atol=0.11) and len(m.durations_s[2]) == 4
    assert np.allclose(m.durations_s[0], 40.0, atol=0.11) and len(m.durations_s[0]) == 4
    assert np.allclose(m.transitions, [[0, 1, 0], [0, 0, 1], [1, 0, 0]])
    assert m.task_s == pytest.approx(10.0, abs=0.11)
    assert m.usable
    back = OperationModel.from_json(json.loads(json.dumps(m.to_json())))
    assert back.names == m.names and np.allclose(back.transitions, m.transitions)


def test_sampling_follows_a_deterministic_cycle():
    m = OperationModel(("a", "b", "c"), np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0.]]),
                       [np.array([10.0]), np.array([20.0]), np.array([30.0])], 12.0)
    ops = m.sample_ops(np.random.default_rng(0), 0, 4.0, np.array([1.0, 7.0, 20.0, 40.0]), 5)
    # a ends at 6 s, b lasts until 26 s, c until 56 s
    assert (ops == [0, 1, 1, 2]).all()
    # longer in the operation than ever observed: it ends now
    late = m.sample_ops(np.random.default_rng(0), 0, 99.0, np.array([0.5]), 3)
    assert (late == 1).all()
    unknown = m.sample_ops(np.random.default_rng(0), 2, None, np.array([1.0, 100.0]), 200)
    assert set(np.unique(unknown[:, 0])) <= {2, 0} and (unknown[:, 0] == 2).mean() > 0.8


def test_sampling_draws_transitions_by_their_frequency():
    m = OperationModel(("a", "b", "c"), np.array([[0, 0.25, 0.75], [1, 0, 0], [1, 0, 0.]]),
                       [np.array([1.0])] * 3, 12.0)
    ops = m.sample_ops(np.random.default_rng(1), 0, 0.0, np.array([1.5]), 4000)
    assert (ops[:, 0] == 2).mean() == pytest.approx(0.75, abs=0.03)


class OpModel:
    """Predicts s = 1 when the operator works on operation 0 (g_h = mu_0), 0 otherwise."""

    def __init__(self, operations):
        mu = np.array([[0.2, 1.0, 0.25], [0.2, -1.0, 0.25], [-0.9, -0.9, 0.25]])
        self.goal_table = GoalTable(("a", "b", "c"), mu, np.full(3, 0.1))
        self.operations = operations
        self.path = None

    def predict(self, X):
        return (np.linalg.norm(X[:, 9:12] - self.goal_table.mu[0], axis=1) < 1e-6) * 1.0


def _ctx(h_op=0, elapsed=5.0):
    return DecisionContext(0.0, PICK, np.array([0.2, 1.0, 0.25]), h_op,
                           BoxState(np.array([9, 9, 9]), 2), GOALS, PICK, elapsed)


def test_rollouts_use_the_learned_future_of_the_operator():
    stay = OperationModel(("a", "b", "c"), np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0.]]),
                          [np.array([1e6]), np.array([1.0]), np.array([1.0])], 10.0)
    gamma, depth = 0.5, 3
    mc = MonteCarloPolicy(OpModel(stay), budget_s=10, discount=gamma, max_depth=depth,
                          max_rollouts=2048, human="operations", decide_at="end_of_pick")
    d = mc.select(_ctx())
    future = sum(gamma ** (i + 1) for i in range(depth))
    # root 1 (g_h = mu_0 now) + every future step rewarded: the operator stays on a
    assert np.allclose(d.scores, 1.0 + future)
    uni = MonteCarloPolicy(OpModel(stay), budget_s=10, discount=gamma, max_depth=depth,
                           max_rollouts=2048, human="uniform", decide_at="end_of_pick")
    du = uni.select(_ctx())
    # the paper's uniform goals: one step in three rewarded on average
    assert np.allclose(du.scores, 1.0 + future / 3, atol=0.03)


def test_monte_carlo_ops_needs_an_operation_model(tmp_path):
    with pytest.raises(ValueError, match="no usable operation model"):
        MonteCarloPolicy(OpModel(None), human="operations")
    with pytest.raises(ValueError, match="human must be one of"):
        MonteCarloPolicy(OpModel(None), human="psychic")


def test_monte_carlo_ops_in_variant_2_stays_in_the_shrinking_set():
    from runtime.config import load_scenario

    ops = OperationModel(("a", "b", "c"), np.array([[0, .5, .5], [.5, 0, .5], [.5, .5, 0]]),
                         [np.array([30.0, 45.0, 60.0])] * 3, 16.0)
    p = make_policy("monte-carlo-ops", load_scenario("paper-real-calm"), model=OpModel(ops),
                    mc_budget_s=0.01)
    c = _ctx()
    c.boxes = BoxState(np.array([3, 3, 3]), 2, np.array([3, 1, 3]))
    assert p.select(c).action == 1


def test_a_malformed_operation_model_in_model_json_is_named(tmp_path, trained_model):
    d = tmp_path / "m"
    SlowdownModel.load(trained_model[0]).save(d)
    meta = json.loads((d / "model.json").read_text())
    assert "operations" in meta
    meta["operations"]["transitions"] = [[1.0]]
    (d / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelError, match="operations"):
        SlowdownModel.load(d)


class BoxZeroModel:
    """Predicts s = 1 for box 0 and 0 for every other box, whatever the operator does."""

    def __init__(self):
        self.goal_table = GoalTable(("a", "b", "c"), np.eye(3), np.full(3, 0.1))
        self.operations = None
        self.path = None

    def predict(self, X):
        return (np.linalg.norm(X[:, 6:9] - GOALS[0], axis=1) < 1e-6) * 1.0


def test_greedy_rollouts_save_the_good_box_for_later_steps():
    gamma = 0.5
    mc = MonteCarloPolicy(BoxZeroModel(), budget_s=10, discount=gamma, max_depth=3,
                          max_rollouts=256, rollout="greedy", decide_at="end_of_pick")
    c = _ctx()
    c.boxes = BoxState(np.array([2, 9, 9]), 2, np.array([0, 0, 0]))
    d = mc.select(c)
    # box 0 now: one more box-0 step left for the rollout; another box now: two
    assert d.scores[0] == pytest.approx(1 + gamma)
    assert d.scores[1] == pytest.approx(gamma + gamma ** 2)
    assert d.action == 0
    with pytest.raises(ValueError, match="rollout must be one of"):
        MonteCarloPolicy(BoxZeroModel(), rollout="clairvoyant")
