"""The field trial's schedule and sequential test on made-up arms (counts of trials, seeded)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.fieldtrial.schedule import BlockSchedule, ScheduleError
from runtime.fieldtrial.sequential import SequentialTest, TrialConfig, TrialError


def run(times_a, times_b, cfg: TrialConfig, seed: int) -> SequentialTest:
    """One trial on made-up arms: the schedule of ``seed``, task k of arm X takes the next of
    X's made-up times."""
    sched, test = BlockSchedule(seed, cfg.block), SequentialTest(cfg)
    it = {"A": iter(times_a), "B": iter(times_b)}
    while not test.done:
        arm = sched.arm(test.tasks)
        test.observe(arm, next(it[arm]))
    return test


@pytest.mark.parametrize("block", [2, 4, 6])
def test_schedule_is_balanced_after_every_block_and_reproducible(block):
    s = BlockSchedule(42, block)
    arms = s.arms(20 * block)
    for b in range(20):
        blk = arms[b * block:(b + 1) * block]
        assert blk.count("A") == blk.count("B") == block // 2
    assert arms == BlockSchedule(42, block).arms(20 * block)  # the same from the seed
    assert arms != BlockSchedule(43, block).arms(20 * block)  # another seed, another order
    # random access (a resumed trial asks for slot k without the ones before)
    assert [BlockSchedule(42, block).arm(k) for k in range(len(arms))][::-1] == arms[::-1]
    # both orders occur (the order is drawn, not fixed)
    firsts = {tuple(arms[b * block:(b + 1) * block]) for b in range(20)}
    assert len(firsts) > 1


def test_schedule_rejects_odd_blocks():
    with pytest.raises(ScheduleError, match="even"):
        BlockSchedule(0, 3)


@pytest.mark.parametrize("kind", ["normal", "skewed"])
def test_equal_arms_give_a_wrong_winner_at_most_alpha(kind):
    """1000 trials per kind of made-up equal arms, each looked at after every task up to the
    task limit: a winner is declared in at most alpha = 5 % of them (the test's promise),
    where a fixed-sample 95 % interval looked at after every task errs far more often."""
    cfg = TrialConfig(margin_s=0.5, alpha=0.05, max_tasks=200, block=2, min_blocks=10)
    rng = np.random.default_rng(7 if kind == "normal" else 8)
    wrong = naive_wrong = 0
    n_trials = 1000
    for i in range(n_trials):
        if kind == "normal":
            a, b = rng.normal(20.0, 4.0, 200), rng.normal(20.0, 4.0, 200)
        else:  # exec times with a long right tail (the safety system's stops)
            a, b = 12.0 + rng.lognormal(1.5, 0.8, 200), 12.0 + rng.lognormal(1.5, 0.8, 200)
        t = run(a, b, cfg, seed=i)
        wrong += t.verdict in ("A", "B")
        # the naive interval on the same pairs, peeked at after every pair
        d = np.array([pa - pb for pa, pb in _pairs(t)])
        for n in range(cfg.min_blocks, len(d) + 1):
            m, se = d[:n].mean(), d[:n].std(ddof=1) / math.sqrt(n)
            if m + 1.96 * se <= -cfg.margin_s or m - 1.96 * se >= cfg.margin_s:
                naive_wrong += 1
                break
    assert wrong <= 0.05 * n_trials, f"{wrong} wrong winners in {n_trials} equal-arm trials"
    assert naive_wrong > 2 * max(wrong, 10), (wrong, naive_wrong)


def _pairs(t: SequentialTest):
    half = t.cfg.block // 2
    blk: dict = {"A": [], "B": []}
    for arm, x in t.history:
        blk[arm].append(x)
        if len(blk["A"]) == len(blk["B"]) == half:
            yield sum(blk["A"]) / half, sum(blk["B"]) / half
            blk = {"A": [], "B": []}


def test_a_real_difference_is_found_with_the_right_winner():
    cfg = TrialConfig(margin_s=1.0, alpha=0.05, max_tasks=400)
    rng = np.random.default_rng(3)
    verdicts, tasks = [], []
    for i in range(200):
        t = run(np.clip(rng.normal(16.0, 3.0, 400), 5.0, None),
                np.clip(rng.normal(20.0, 5.0, 400), 5.0, None), cfg, seed=i)
        verdicts.append(t.verdict)
        tasks.append(t.tasks)
    assert verdicts.count("A") >= 190 and "B" not in verdicts
    assert np.median(tasks) < 200
    # the other way round: B wins
    t = run(rng.normal(20.0, 5.0, 400), rng.normal(16.0, 3.0, 400), cfg, seed=1)
    assert t.verdict == "B"


def test_equivalence_inside_the_margin_and_the_task_limit():
    rng = np.random.default_rng(5)
    cfg = TrialConfig(margin_s=2.0, alpha=0.05, max_tasks=2000)
    t = run(rng.normal(18.0, 1.0, 2000), rng.normal(18.0, 1.0, 2000), cfg, seed=0)
    assert t.verdict == "equivalent"
    st = t.state()
    assert -2.0 < st["lo_s"] <= st["diff_s"] <= st["hi_s"] < 2.0
    # a short limit: undecided, stopped exactly there
    t = run(rng.normal(18.0, 4.0, 100), rng.normal(18.0, 4.0, 100),
            TrialConfig(margin_s=0.2, max_tasks=30), seed=0)
    assert t.verdict == "undecided" and t.stopped_at_task == 30 and t.tasks == 30


def test_no_verdict_before_min_blocks_and_tasks_must_follow_the_schedule():
    cfg = TrialConfig(margin_s=1.0, min_blocks=10)
    t = SequentialTest(cfg)
    for _ in range(9):  # a huge difference, but only 9 blocks
        t.observe("A", 10.0)
        t.observe("B", 30.0 + t.tasks % 3)
    assert t.verdict is None and t.state()["blocks"] == 9
    t.observe("A", 10.0)
    with pytest.raises(TrialError, match="schedule"):
        t.observe("A", 10.0)  # the block already holds its A task
    assert t.observe("B", 31.0) == "A"
    with pytest.raises(TrialError, match="ended"):
        t.observe("A", 10.0)
