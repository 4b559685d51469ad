"""The ops feature set: the operations model's forecast (where the operator's goal will be, the
time left in the operation) as inputs, the same on a recording (training) and live (a decision
of the simulated cell), stored with the model and used by the schedulers."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.dataset import DatasetWriter, load_dataset
from runtime.learning.features import (
    FEATURE_SETS,
    MOTION_EXTRA,
    OPS_EXTRA,
    PAPER_FEATURES,
    T_OP_CAP_S,
    build_features,
    model_inputs,
    ops_forecast,
)
from runtime.learning.opmodel import OperationModel

MU = np.array([[0.0, 1.0, 0.2], [1.0, 0.0, 0.2], [2.0, 2.0, 0.2]])


def _ops() -> OperationModel:
    trans = np.array([[0.0, 0.75, 0.25], [0.5, 0.0, 0.5], [1.0, 0.0, 0.0]])
    durs = [np.array([10.0, 20.0, 30.0]), np.array([4.0]), np.array([])]
    return OperationModel(("a", "b", "c"), trans, durs, task_s=10.0)


def test_the_forecast_is_the_conditional_duration_and_the_mixed_goal():
    ops = _ops()
    f = ops_forecast(ops, MU, [0, 0, 0, 1, 2], [15.0, 0.0, 35.0, 1.0, 3.0])
    nxt0 = 0.75 * MU[1, :2] + 0.25 * MU[2, :2]
    # 15 s spent: durations 20 and 30 remain; 5 s ahead (half a 10 s task) only 30 does
    np.testing.assert_allclose(f[0], [*(0.5 * MU[0, :2] + 0.5 * nxt0), 25.0 - 15.0])
    # just begun: every duration is longer than 5 s, the operator stays at its goal
    np.testing.assert_allclose(f[1], [*MU[0, :2], 20.0])
    # longer than ever seen: about to end, the next goals
    np.testing.assert_allclose(f[2], [*nxt0, 0.0])
    nxt1 = 0.5 * MU[0, :2] + 0.5 * MU[2, :2]
    np.testing.assert_allclose(f[3], [*nxt1, 3.0])  # 4 s duration, 1 s spent, 5 s ahead
    np.testing.assert_allclose(f[4], [*MU[0, :2], 0.0])  # never seen to its end
    big = OperationModel(("a", "b", "c"), ops.transitions, [np.array([500.0])] * 3, 10.0)
    assert ops_forecast(big, MU, [0], [1.0])[0, 2] == T_OP_CAP_S


def test_the_ops_set_extends_the_motion_set():
    assert FEATURE_SETS["ops"] == PAPER_FEATURES + MOTION_EXTRA + OPS_EXTRA
    assert len(FEATURE_SETS["ops"]) == 18


class _OpsModel:
    feature_set = "ops"
    t_op_default_s = 12.0

    class goal_table:  # noqa: N801 - stands for a GoalTable
        mu = MU

    operations = _ops()


def test_decision_inputs_forecast_from_the_models_operations():
    goals = np.array([[0.1, 0.5, 0.05], [0.5, -0.5, 0.05]])
    X, notes = model_inputs(_OpsModel(), np.zeros(3), np.ones(3), goals, MU[0],
                            np.array([0.3, -0.2]), 15.0)
    assert X.shape == (2, 18) and notes == []
    np.testing.assert_allclose(X[:, 12:15], [[0.3, -0.2, 15.0]] * 2, atol=1e-6)
    np.testing.assert_allclose(X[:, 15:], np.repeat(ops_forecast(_ops(), MU, [0], [15.0]), 2,
                                                    axis=0), atol=1e-6)
    # the operation named explicitly and the one whose goal g_h is: the same inputs
    X2, _ = model_inputs(_OpsModel(), np.zeros(3), np.ones(3), goals, MU[0],
                         np.array([0.3, -0.2]), 15.0, h_op=0)
    np.testing.assert_array_equal(X, X2)
    # unknown time in the operation: the training mean, for the forecast too
    X, notes = model_inputs(_OpsModel(), np.zeros(3), np.ones(3), goals, MU[1])
    np.testing.assert_allclose(X[0, 15:], ops_forecast(_ops(), MU, [1], [12.0])[0], atol=1e-6)
    assert len(notes) == 2
    # several future states at once (Monte Carlo's rollout table): each row its own goal
    X, _ = model_inputs(_OpsModel(), np.zeros(3), np.ones((3, 3)), np.zeros((3, 3)), MU,
                        (0.0, 0.0), 12.0)
    np.testing.assert_allclose(X[:, 15:], ops_forecast(_ops(), MU, [0, 1, 2], [12.0] * 3),
                               atol=1e-6)


def test_a_recording_needs_the_operations_model_for_the_ops_set(tmp_path):
    w = DatasetWriter(tmp_path / "d", "unit", 0.1, ["a", "b"], ["B0"])
    w.new_run()
    for i in range(30):
        w.sample(0.1 * i, (0.4, 0.0, 0.2), (1.0, 1.0, 0.25), (0.4, 0.5, 0.05), i // 10 % 2, 0.5)
    w.close()
    ds = load_dataset(tmp_path / "d")
    from runtime.learning.features import goal_table_from_dataset

    with pytest.raises(ValueError, match="operations model"):
        build_features(ds, goal_table_from_dataset(ds), 0.5, "ops")


def _writer(cfg, path) -> DatasetWriter:
    return DatasetWriter(path, cfg.name, cfg.dt_s, [a.button for a in cfg.human.areas],
                         [b.name for b in cfg.robot.boxes])


@pytest.fixture(scope="module")
def ops_model(tmp_path_factory):
    """An ops model of the place_s target, trained on a little simulated data, saved, loaded."""
    from runtime.config import load_scenario
    from runtime.episode import EpisodeRunner
    from runtime.learning.model import SlowdownModel
    from runtime.learning.train import train_model
    from runtime.scheduling import make_policy

    tmp = tmp_path_factory.mktemp("ops")
    cfg = load_scenario("paper-real")
    w = _writer(cfg, tmp / "data")
    for run in range(2):  # random-policy runs, as collect records them
        w.new_run()
        EpisodeRunner(cfg, seed=500 + run, sink=w.sample,
                      policy_factory=lambda e, s=run: make_policy("random", cfg, seed=s)
                      ).run(cfg.tasks_per_run)
    w.close()
    ds = load_dataset(tmp / "data")
    res = train_model(ds, horizon_s=10.0, hidden_layers=3, max_epochs=3, seed=0,
                      feature_set="ops", target="place_s", pick_m=cfg.robot.pick_position_m)
    res.model.save(tmp / "m")
    return cfg, ds, res.model, SlowdownModel.load(tmp / "m", cfg)


def test_an_ops_model_stores_the_operations_it_was_trained_with(ops_model):
    cfg, ds, trained, m = ops_model
    assert m.feature_set == "ops" and m.meta["features"][-3:] == list(OPS_EXTRA)
    assert m.operations is not None and m.operations.usable
    # trained with the operations model learned from its data, as model.json stores it
    assert m.operations.to_json() == OperationModel.from_dataset(ds).to_json()
    for a, b in zip(trained.operations.durations_s, m.operations.durations_s, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(trained.operations.transitions, m.operations.transitions)
    w = build_features(ds, m.goal_table, 10.0, "ops", "place_s", cfg.robot.pick_position_m,
                       m.operations)
    np.testing.assert_allclose(m.predict(w.X[:50]), trained.predict(w.X[:50]), rtol=1e-5)
    assert np.ptp(w.X[:, 17]) > 1.0  # t_left varies within the data


def test_a_decision_gets_the_ops_inputs_the_recording_has_at_its_sample(ops_model, tmp_path):
    """Greedy on the simulated cell with the loaded model, recorded as collect records: every
    decision's inputs (but g_r, the candidate box) are that sample's row of the recording."""
    from runtime.episode import EpisodeRunner
    from runtime.scheduling.learned import GreedyPolicy

    cfg, _, _, m = ops_model
    seen: list[tuple[float, np.ndarray]] = []

    class Recorded(GreedyPolicy):
        def select(self, ctx):
            d = super().select(ctx)
            X, _ = model_inputs(self.model, ctx.x_r, ctx.x_h, ctx.action_goals[:1],
                                self.model.goal_table.mu[ctx.h_op], ctx.v_h,
                                ctx.h_op_elapsed_s)
            if "fallback" not in d.info:
                seen.append((ctx.t_s, X[0]))
            return d

    w = _writer(cfg, tmp_path / "live")
    w.new_run()
    er = EpisodeRunner(cfg, seed=11, policy_factory=lambda e: Recorded(m), sink=w.sample)
    res = er.run(12)
    w.close()
    assert len(res.tasks) == 12
    ds = load_dataset(tmp_path / "live")
    rec = build_features(ds, m.goal_table, 0.1, "ops", "mean_s", None, m.operations)
    row_at = {round(float(ds.t_s[i]), 3): k for k, i in enumerate(rec.index)}
    compared = 0
    cols = np.r_[0:6, 9:18]
    for t, x in seen:
        k = row_at.get(round(t, 3))
        if k is None:
            continue
        np.testing.assert_allclose(x[cols], rec.X[k, cols], atol=2e-3)
        compared += 1
    assert compared >= 6  # most decisions have every input observed


def test_greedy_and_monte_carlo_run_on_an_ops_model(ops_model):
    from runtime.scheduling.base import BoxState, DecisionContext
    from runtime.scheduling.learned import GreedyPolicy, MonteCarloPolicy

    cfg, _, _, m = ops_model
    ctx = DecisionContext(0.0, np.array(cfg.robot.pick_position_m) + (0, 0, 0.15),
                          np.array([0.3, 1.2, 0.25]), 1, BoxState.from_config(cfg),
                          cfg.action_goals(), np.array(cfg.robot.pick_position_m),
                          h_op_elapsed_s=4.0, v_h=np.array([0.0, 0.4]))
    d = GreedyPolicy(m).select(ctx)
    X, _ = model_inputs(m, ctx.x_r, ctx.x_h, cfg.action_goals(), m.goal_table.mu[1], ctx.v_h,
                        4.0)
    seconds = m.predict(X)
    np.testing.assert_allclose(d.scores, -seconds, rtol=1e-5)
    assert d.action == int(np.argmin(seconds)) and "fallback" not in d.info
    mc = MonteCarloPolicy(m, budget_s=float("inf"), max_rollouts=4096, human="operations",
                          rollout="greedy")
    d = mc.select(ctx)
    assert np.isfinite(d.scores[ctx.available]).all() and d.info["rollouts"] > 0
