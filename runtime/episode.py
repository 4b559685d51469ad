"""Runs pick-and-place tasks on the simulated cell with a policy: the loop behind `collect`,
`evaluate` and the oracle. It goes through the driver interfaces (robot, tracker, buttons,
clock) only, as the cell controller does, plus ``SimCell.fork`` for the oracle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from runtime.learning.features import HumanHistory
from runtime.scheduling.base import BoxState, Decision, DecisionContext, Policy
from runtime.tasks import CellGeometry, Sequencer
from sim_backends.cell import SimCell


@dataclass
class TaskRecord:
    task: int
    box: int
    start_s: float
    end_s: float
    pick_s: float  # duration of the pick part
    scaling_mean: float  # mean s over the task's ticks
    scores: list[float] | None = None
    fallback: str | None = None  # why the policy did not decide from a fresh human estimate

    @property
    def exec_time_s(self) -> float:
        return self.end_s - self.start_s


@dataclass
class EpisodeResult:
    tasks: list[TaskRecord] = field(default_factory=list)
    s_samples: list[float] = field(default_factory=list)  # s at every tick during tasks
    n_samples: int = 0


SampleSink = Callable[[float, np.ndarray, np.ndarray | None, np.ndarray, int, float], None]


class EpisodeRunner:
    """One simulated run: ``n_tasks`` pick-and-place tasks chosen by ``policy``.

    ``decide_at``: "end_of_pick" (greedy and the baselines: decide when the item is gripped,
    with the state then) or "start_of_pick" (Monte Carlo: plan during the pick, as the paper);
    by default the policy's own ``decide_at``.
    ``sink(t, x_r, x_h, g_r, h_op, s)`` receives every 10 Hz sample (the collect recorder).
    ``explore`` (:class:`runtime.scheduling.explore.Exploration`) is applied to each decision
    after the policy took it; ``on_decision(task, ctx, decision, probabilities, epsilon)``
    receives each decision taken with the state it was taken in, the probability of each
    available box under the policy with its exploration, and the exploration probability in
    force; ``on_task_end(record)`` each finished :class:`TaskRecord` (the collect recorder's
    decision log, runtime/collect.py).
    """

    def __init__(self, cfg, seed: int, policy_factory: Callable[[EpisodeRunner], Policy],
                 decide_at: str | None = None, sink: SampleSink | None = None,
                 tracker_noise_m: float = 0.0, explore=None,
                 on_decision: Callable[..., None] | None = None,
                 on_task_end: Callable[[TaskRecord], None] | None = None) -> None:
        self.cfg = cfg
        self.cell = SimCell(cfg, seed=seed, tracker_noise_m=tracker_noise_m, joint_model=False)
        for dev in (self.cell.robot, self.cell.tracker, self.cell.buttons):
            dev.connect()
        self.geo = CellGeometry(cfg.robot)
        self.boxes = BoxState.from_config(cfg)
        self.h_op: int | None = cfg.human.start_area
        self.h_op_since_s: float | None = None  # the run starts part-way through an operation
        self.button_ops = {a.button: j for j, a in enumerate(cfg.human.areas)}
        self.sink = sink
        self.explore = explore
        self.on_decision = on_decision
        self.on_task_end = on_task_end
        self.g_r = np.array(cfg.robot.pick_position_m, dtype=float)
        self.sample_every = max(1, round(0.1 / cfg.dt_s))
        self.human_track = HumanHistory(0.1)  # the 10 Hz samples of x_h (velocity feature)
        self.policy = policy_factory(self)
        self.decide_at = decide_at or getattr(self.policy, "decide_at", "end_of_pick")

    # ------------------------------------------------------------------ observation
    def context(self) -> DecisionContext:
        c = self.cell
        est = c.tracker.read_latest()
        return DecisionContext(
            t_s=c.clock.now_s(), x_r=c.robot.read_latest().x_r_m,
            x_h=est.position_m if est.ok else None, h_op=self.h_op, boxes=self.boxes,
            action_goals=self.geo.boxes, pick_m=self.geo.pick,
            h_op_elapsed_s=None if self.h_op_since_s is None else c.t_s - self.h_op_since_s,
            v_h=self.human_track.velocity(),
        )

    def _tick(self, res: EpisodeResult | None) -> None:
        c = self.cell
        c.clock.sleep_until(c.t_s + c.dt_s)
        for ev in c.buttons.poll():
            op = self.button_ops.get(ev.button)
            if op is not None:
                if op != self.h_op:
                    self.h_op_since_s = c.t_s
                self.h_op = op
        s = c.robot.read_latest().speed_scaling
        if res is not None:
            res.s_samples.append(s)
        if c.tick % self.sample_every == 0:
            est = c.tracker.read_latest()
            x_h = est.position_m if est.ok else None
            self.human_track.push(c.t_s, x_h)
            if self.sink is not None:
                self.sink(c.t_s, c.robot.pos.copy(), x_h, self.g_r,
                          -1 if self.h_op is None else self.h_op, s)
                if res is not None:
                    res.n_samples += 1

    def _run_steps(self, seq: Sequencer, res: EpisodeResult | None) -> None:
        while not seq.tick(self.cell.t_s):
            self.g_r = seq.goal_m
            self._tick(res)

    # ------------------------------------------------------------------ one place action
    def place_duration_s(self, box: int) -> float:
        """Duration of the place action into ``box`` from the current world state, on a fork
        of the world (for the oracle)."""
        world = self.cell.fork()
        seq = Sequencer(world.robot, self.cfg.robot.speed_mps, self.cfg.robot.accel_mps2)
        t0 = world.t_s
        seq.start(self.geo.place_steps(box), t0)
        while not seq.tick(world.t_s):
            world.step()
        return world.t_s - t0

    # ------------------------------------------------------------------ the run
    def _take(self, task: int, ctx: DecisionContext, d: Decision) -> Decision:
        """The decision taken: the policy's, explored; reported to ``on_decision``."""
        if self.explore is None and self.on_decision is None:
            return d
        from runtime.scheduling.explore import mixed_probabilities, policy_probabilities

        avail = ctx.available
        eps = 0.0 if self.explore is None else self.explore.epsilon_in_force(avail, ctx.t_s)
        probs = None
        if self.on_decision is not None:
            probs = mixed_probabilities(policy_probabilities(self.policy, avail, d), eps)
        if self.explore is not None:
            d = self.explore.apply(d, avail, ctx.t_s)
        if self.on_decision is not None:
            self.on_decision(task, ctx, d, probs, eps)
        return d

    def run(self, n_tasks: int, stop: Callable[[], bool] | None = None) -> EpisodeResult:
        """Run ``n_tasks`` tasks, or fewer when ``stop()`` turns true (checked after each)."""
        res = EpisodeResult()
        c = self.cell
        rc = self.cfg.robot
        seq = Sequencer(c.robot, rc.speed_mps, rc.accel_mps2)
        for k in range(n_tasks):
            n0 = len(res.s_samples)
            t0 = c.t_s
            decision = ctx = None
            if self.decide_at == "start_of_pick":
                ctx = self.context()
                decision = self.policy.select(ctx)
            seq.start(self.geo.pick_steps(), c.t_s)
            self._run_steps(seq, res)
            t_pick = c.t_s - t0
            if decision is None:
                ctx = self.context()
                decision = self.policy.select(ctx)
            decision = self._take(k, ctx, decision)
            box = decision.action
            seq.start(self.geo.place_steps(box), c.t_s)
            self._run_steps(seq, res)
            self.boxes.place(box)
            s_task = res.s_samples[n0:]
            res.tasks.append(TaskRecord(
                k, box, t0, c.t_s, t_pick, float(np.mean(s_task)) if s_task else 1.0,
                None if decision.scores is None else [float(v) for v in decision.scores],
                decision.info.get("fallback")))
            if self.on_task_end is not None:
                self.on_task_end(res.tasks[-1])
            if self.cfg.variant == 2 and self.boxes.all_full:
                t_end = c.t_s + self.cfg.box_replace_s
                while c.t_s + 1e-9 < t_end:
                    self._tick(None)
                self.boxes.replace_all()
            if stop is not None and stop():
                break
        return res
