"""Simulated field trials (runtime/fieldtrial/sim.py, bench/field_trial.py): each task runs its
arm's policy, in the schedule's order, and the verdict is the test's on the task times."""

from __future__ import annotations

from runtime.config import load_scenario
from runtime.fieldtrial.schedule import BlockSchedule
from runtime.fieldtrial.sequential import SequentialTest, TrialConfig
from runtime.fieldtrial.sim import run_trial
from runtime.scheduling import make_policy


class Spy:
    """Wraps a policy and notes the task count whenever it is asked."""

    def __init__(self, policy, arm, log):
        self.policy, self.arm, self.log = policy, arm, log
        self.decide_at = getattr(policy, "decide_at", "end_of_pick")
        self.name = policy.name

    def select(self, ctx):
        self.log.append(self.arm)
        return self.policy.select(ctx)


def test_a_simulated_trial_runs_each_arm_in_the_schedules_order():
    cfg = load_scenario("paper-real")
    asked: list[str] = []

    def make(cfg, er, arm, seed):
        return Spy(make_policy("reactive" if arm == "A" else "round-robin", cfg, seed=seed),
                   arm, asked)

    tc = TrialConfig(margin_s=1.0, max_tasks=24, min_blocks=4)
    r = run_trial(cfg, make, 9, tc)
    assert r.tasks == len(r.times) == len(asked)
    assert asked == [a for a, _ in r.times] == BlockSchedule(9, 2).arms(r.tasks)
    t = SequentialTest(tc)
    for arm, x in r.times:
        t.observe(arm, x)
    assert t.verdict == r.verdict and t.state()["diff_s"] == r.diff_s
    again = run_trial(cfg, make, 9, tc)  # seeded: the same trial
    assert again.times == r.times and again.verdict == r.verdict
