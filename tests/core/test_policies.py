"""Each policy: choices within the available set, variant 2's shrinking set, the empty set,
the learned policies' use of the model, and the fallbacks without a human estimate."""

import math

import numpy as np
import pytest

from runtime.config import load_scenario
from runtime.scheduling import NoActionAvailable, make_policy
from runtime.scheduling.base import BoxState, DecisionContext, GoalTable
from runtime.scheduling.learned import GreedyPolicy, MonteCarloPolicy, ReferenceMonteCarlo

GOALS = np.array([[0.25, 0.6, 0.05], [0.75, 0.69, 0.05], [0.75, -0.69, 0.05],
                  [0.25, -0.6, 0.05]])
PICK = np.array([0.6, 0.0, 0.05])


def ctx(x_h=(0.2, 1.0, 0.25), h_op=0, fill=(0, 0, 0, 0), variant=2):
    boxes = BoxState(np.array([3, 3, 3, 3]), variant, np.array(fill))
    return DecisionContext(0.0, PICK + [0, 0, 0.15], None if x_h is None else np.array(x_h),
                           h_op, boxes, GOALS, PICK)


class DistanceModel:
    """A stand-in predictor for unit tests of the policies: mean s grows with the distance
    between the candidate box and the human (x_h), as a staircase would."""

    def __init__(self):
        mu = np.array([[0.2, 1.0, 0.25], [0.2, -1.0, 0.25], [-0.9, -0.9, 0.25]])
        self.goal_table = GoalTable(("a", "b", "c"), mu, np.full(3, 0.1))
        self.calls = 0

    def predict(self, X):
        self.calls += 1
        return np.clip(np.linalg.norm(X[:, 6:9] - X[:, 3:6], axis=1) / 2.0, 0, 1)

    predict_torch = predict


def test_box_state_variants():
    b = BoxState(np.array([1, 2]), 2)
    b.place(0)
    assert b.available() == [1]
    b.place(1)
    b.place(1)
    assert b.available() == [] and b.all_full
    with pytest.raises(ValueError):
        b.place(0)
    b.replace_all()
    assert b.available() == [0, 1]
    v1 = BoxState(np.array([1, 1]), 1)
    v1.place(0)
    assert v1.available() == [0, 1]  # replaced at once


@pytest.mark.parametrize("name", ["random", "round-robin", "reactive", "nearest-reactive",
                                  "greedy", "monte-carlo"])
def test_choices_stay_in_the_shrinking_set(name):
    cfg = load_scenario("paper-real-calm")
    p = make_policy(name, cfg, model=DistanceModel(), seed=0, mc_budget_s=0.01)
    c = ctx(fill=(3, 0, 3, 0))
    for _ in range(10):
        assert p.select(c).action in (1, 3)
    c = ctx(fill=(3, 3, 3, 0))
    assert p.select(c).action == 3
    with pytest.raises(NoActionAvailable):
        p.select(ctx(fill=(3, 3, 3, 3)))


def test_nearest_reactive_takes_the_nearest_pair_and_in_it_the_far_box():
    p = make_policy("nearest-reactive", load_scenario("paper-real-calm"))
    # boxes 0 and 3 are 0.695 m from the pick point, 1 and 2 0.706 m: within 5 cm, all four
    # count as nearest; the operator on the left: the right box furthest from them
    assert p.select(ctx(x_h=(0.2, 1.0, 0.25), variant=1)).action == 2
    far = ctx(x_h=(0.2, 1.0, 0.25), variant=1)
    far.action_goals = GOALS + np.array([[0.0, 0.0, 0.0], [0.3, 0.3, 0.0], [0.3, -0.3, 0.0],
                                         [0.0, 0.0, 0.0]])  # 1 and 2 moved out of the pair
    assert p.select(far).action == 3
    d = p.select(ctx(x_h=None, variant=1))
    assert d.action == 0 and "nearest box" in d.info["fallback"]


def test_round_robin_order_skips_full_boxes():
    p = make_policy("round-robin", load_scenario("paper-real-calm"))
    assert [p.select(ctx()).action for _ in range(5)] == [0, 1, 2, 3, 0]
    assert p.select(ctx(fill=(0, 3, 3, 0))).action == 3


def test_reactive_takes_the_box_furthest_from_the_human():
    p = make_policy("reactive", load_scenario("paper-real-calm"))
    # human at (0.2, 1.0): the boxes are 0.45, 0.66, 1.79 and 1.61 m away; box 2 is furthest
    assert p.select(ctx(x_h=(0.2, 1.0, 0.25))).action == 2
    assert p.select(ctx(x_h=(0.2, -1.0, 0.25))).action == 1  # mirrored: box 1 (1.79 m)
    # box 2 full (variant 2): the furthest of the others, box 3 (1.61 m)
    assert p.select(ctx(x_h=(0.2, 1.0, 0.25), fill=(0, 0, 3, 0))).action == 3


def test_greedy_one_batched_call_and_argmax():
    m = DistanceModel()
    g = GreedyPolicy(m)
    d = g.select(ctx(x_h=(0.2, 1.0, 0.25)))
    assert m.calls == 1
    assert d.action == int(np.nanargmax(d.scores)) and d.action in (2, 3)
    assert np.isnan(g.select(ctx(fill=(3, 0, 0, 0))).scores[0])


class _Fixed:
    """A heuristic stand-in that always takes one box."""

    def __init__(self, box: int) -> None:
        self.box = box

    def select(self, c):
        from runtime.scheduling.base import Decision

        return Decision(self.box)


def test_anchored_greedy_keeps_the_heuristic_unless_the_model_predicts_a_clear_gain():
    m = DistanceModel()
    c = ctx(x_h=(0.2, 1.0, 0.25), variant=1)
    plain = GreedyPolicy(m).select(c)
    scores = plain.scores
    best = plain.action
    # the anchor on the second-best box, and margins on either side of its predicted gap
    second = int(np.argsort(np.nan_to_num(scores, nan=-np.inf))[-2])
    gap = (scores[best] - scores[second]) / abs(scores[second])
    assert gap > 0
    kept = GreedyPolicy(m, _Fixed(second), margin=gap * 1.5).select(c)
    assert kept.action == second and kept.info.get("anchored") is True
    assert np.allclose(kept.scores, scores, equal_nan=True)  # the model's scores are shown
    left = GreedyPolicy(m, _Fixed(second), margin=gap * 0.5).select(c)
    assert left.action == best and "anchored" not in left.info
    assert GreedyPolicy(m, _Fixed(second), margin=0.0).select(c).action == best
    # the anchor agreeing with the model changes nothing
    assert GreedyPolicy(m, _Fixed(best), margin=1.0).select(c).action == best


def test_anchored_greedy_takes_the_cells_best_heuristic_from_the_model_choice():
    from runtime.scheduling.learned import anchor_of

    class _M:
        meta = {"choice": {"heuristics": {"random": {"place_s": 5.0},
                                          "reactive": {"place_s": 9.0},
                                          "nearest-reactive": {"place_s": 8.0}}}}

    assert anchor_of(_M()) == "nearest-reactive"  # random is never an anchor
    _M.meta["choice"]["heuristics"]["reactive"]["place_s"] = 7.0
    assert anchor_of(_M()) == "reactive"
    _M.meta = {}
    assert anchor_of(_M()) == "nearest-reactive"


def test_greedy_without_human_estimate_uses_the_goal_then_round_robin():
    g = GreedyPolicy(DistanceModel())
    d = g.select(ctx(x_h=None, h_op=1))  # operation b: the human is on the right
    assert d.action in (0, 1) and "goal" in d.info["fallback"]
    d = g.select(ctx(x_h=None, h_op=None))
    assert "round-robin" in d.info["fallback"]


def test_monte_carlo_is_deterministic_for_a_seed():
    """Human on the left: the right boxes are worth more; the estimate is reproducible."""
    m = DistanceModel()
    mc = MonteCarloPolicy(m, budget_s=math.inf, max_rollouts=20000, seed=3)
    d1 = mc.select(ctx(fill=(0, 0, 2, 0)))
    d2 = MonteCarloPolicy(m, budget_s=math.inf, max_rollouts=20000, seed=3).select(
        ctx(fill=(0, 0, 2, 0)))
    assert d1.action == d2.action and np.allclose(d1.scores, d2.scores)
    assert d1.info["rollouts"] >= 20000
    assert d1.action in (2, 3)


def test_a_monte_carlo_decision_given_its_live_rollout_count_repeats_it():
    """The replay's way (drivers/streams/): a decision that ran on a time budget is repeated
    exactly with ``ctx.budget_rollouts``, also when a decision before it was cut short."""
    m = DistanceModel()
    live = MonteCarloPolicy(m, budget_s=0.03, seed=4)
    first = live.select(ctx(fill=(0, 0, 2, 0)))
    second = live.select(ctx(x_h=(0.2, -1.0, 0.25), fill=(1, 0, 0, 0)))
    assert first.info["rollouts"] > 0 and second.info["rollouts"] > 0
    again = MonteCarloPolicy(m, budget_s=30.0, seed=4)
    c1 = ctx(fill=(0, 0, 2, 0))
    c1.budget_rollouts = 4 * 2048  # not the live count: as a decision cancelled half way
    assert again.select(c1).info["rollouts"] == 4 * 2048
    c2 = ctx(x_h=(0.2, -1.0, 0.25), fill=(1, 0, 0, 0))
    c2.budget_rollouts = second.info["rollouts"]
    d = again.select(c2)
    assert d.action == second.action and d.info["rollouts"] == second.info["rollouts"]
    np.testing.assert_array_equal(d.scores, second.scores)
    # another decision index draws other numbers: the scores are estimates, not a constant
    other = MonteCarloPolicy(m, budget_s=30.0, seed=4)
    assert not np.array_equal(other.select(c2).scores, second.scores)


def test_reference_and_fast_monte_carlo_agree_on_values():
    """Budgets are rollout counts, not seconds: the same estimates on any machine, loaded or
    not. 1,000 reference rollouts per action are within 0.03 of the fast planner for seeds
    1-3 (measured), so the 0.05 tolerance is not met by one lucky seed."""
    m = DistanceModel()
    c = ctx(fill=(1, 0, 2, 0))
    fast = MonteCarloPolicy(m, budget_s=math.inf, max_rollouts=40000, seed=1).select(c)
    ref = ReferenceMonteCarlo(m, budget_s=None, max_rollouts=1000, seed=1).select(c)
    assert ref.info["rollouts"] == 4 * 1000  # every box open, each evaluated 1,000 times
    ok = ~np.isnan(fast.scores)
    np.testing.assert_allclose(fast.scores[ok], ref.scores[ok], atol=0.05)
    with pytest.raises(ValueError, match="time budget or a rollout count"):
        ReferenceMonteCarlo(m, budget_s=None)


def test_learned_policies_need_a_model():
    cfg = load_scenario("paper-real-calm")
    for name in ("greedy", "monte-carlo"):
        with pytest.raises(ValueError, match="needs a trained model"):
            make_policy(name, cfg)
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("psychic", cfg)


class MotionPlaceModel(DistanceModel):
    """The stand-in with the motion feature set (15 inputs) and the place_s target: the
    predicted place time [s] shrinks with the box's distance from the human and grows with
    the operator's speed towards nothing in particular (so the extra inputs matter)."""

    feature_set = "motion"
    target = "place_s"
    t_op_default_s = 7.0

    def predict(self, X):
        assert X.shape[1] == 15, X.shape
        d = np.linalg.norm(X[:, 6:9] - X[:, 3:6], axis=1)
        return 10.0 - 3.0 * np.clip(d, 0, 2) + np.linalg.norm(X[:, 12:14], axis=1) \
            + 0.01 * X[:, 14]

    predict_torch = predict

    def score(self, pred):
        return -pred


def test_reference_monte_carlo_feeds_the_models_own_inputs_and_scores():
    """A 15-input place-time model: the reference builds the inputs the product does
    (model_inputs / future_inputs) and maximizes minus the time, as the fast planner does;
    they agree on the values and on the box (the one furthest from the operator)."""
    m = MotionPlaceModel()
    c = ctx(fill=(1, 0, 2, 0))
    c.v_h, c.h_op_elapsed_s = np.array([0.3, -0.1]), 4.0
    fast = MonteCarloPolicy(m, budget_s=math.inf, max_rollouts=40000, seed=1).select(c)
    ref = ReferenceMonteCarlo(m, budget_s=None, max_rollouts=1000, seed=1).select(c)
    ok = ~np.isnan(fast.scores)
    np.testing.assert_allclose(fast.scores[ok], ref.scores[ok], atol=0.1)
    assert ref.action == fast.action == 2  # the box furthest from x_h = (0.2, 1.0)
    assert np.all(ref.scores[ok] < 0)  # minus seconds


def test_reference_monte_carlo_raises_a_workers_error():
    class Broken(DistanceModel):
        def predict_torch(self, X):
            raise RuntimeError("the network is gone")

    with pytest.raises(RuntimeError, match="the network is gone"):
        ReferenceMonteCarlo(Broken(), budget_s=None, max_rollouts=3, seed=1).select(ctx())
