"""Tick phase 4 of the cell controller (runtime/controller/core.py): the current state's
activity. In a motion state, advance the motion sequence and watch the move (the motion
watchdog: progress time against the nominal duration, see core.py's module docstring); in
selecting, poll the decision (with the conservative fallback when the policy cannot decide);
waiting for boxes, wait for the operator's "boxes replaced"; several zero-time steps chained in
one tick (the end of a pick, the decision, the first place move); the end of a task
(:class:`TaskSummary`, the ``task_end`` event, the model check). A mixin of
:class:`~runtime.controller.core.CellController`: the state it reads and writes is the
controller's.
"""

from __future__ import annotations

import math
import traceback
from dataclasses import dataclass

import numpy as np

from drivers.base import DeviceError
from drivers.streams.errors import StreamDivergence, StreamEnd
from runtime.collect import decision_record
from runtime.controller.machine import MOTION_STATES
from runtime.scheduling.explore import mixed_probabilities, policy_probabilities
from runtime.tasks import MotionFailed, StepKind

#: why the UR driver refuses a motion when the link is the problem (drivers/ur/motion.py
#: URRobot._motion_blocker): such a failed motion is a lost connection, not a fault
LINK_REFUSALS = ("readings are stale", "connection lost", "not connected")


@dataclass
class _Watch:
    key: tuple[int, int]
    label: str
    started_s: float
    nominal_s: float
    progress_s: float = 0.0


@dataclass
class TaskSummary:
    task: int
    box: int
    start_s: float
    end_s: float
    pick_s: float
    scaling_mean: float
    policy: str
    fallback: str = ""

    @property
    def exec_time_s(self) -> float:
        return self.end_s - self.start_s


class ActivityPhase:
    """The current state's activity, each tick (a controller mixin)."""

    # ------------------------------------------------------------------ state activities
    def _run_state(self, now: float) -> None:
        for _ in range(8):  # zero-time steps chained in one tick
            st = self.state
            if st in MOTION_STATES:
                progressed = self._run_motion(st, now)
            elif st == "selecting":
                progressed = self._run_selecting()
            elif st == "waiting_for_boxes":
                progressed = self._run_box_wait(now)
            elif st == "idle" and self._autostart:
                self._autostart = False
                progressed = self._send("start", "autostart")
                if not progressed:
                    self._event("command_refused", command="start (autostart)",
                                reason=self._not_ready_reason())
            else:
                progressed = False
            if not progressed:
                return

    def _fault(self, reason: str) -> None:
        self.fault_reason = reason
        self._event("fault", reason=reason, state=self.state, task=self.task)
        self._send("fault", reason)

    def _robot_problem(self, err: Exception | None = None) -> bool:
        """Re-read the robot after a refused or failed motion: a stop or a lost link explains
        it, and is a pause, not a fault."""
        try:
            rs = self.robot.read_latest()
        except DeviceError:
            rs = None
        # a frozen stream: the driver refuses motions on stale readings before its watchdog
        # calls the connection lost (and, on a loaded PC, until its watchdog has seen the
        # readings fresh again), so an old reading, or a motion refused for the link's sake,
        # is a link problem here too: a pause that clears after fresh readings, not a fault
        stale = self.now_s - rs.t_s > min(self.settings.robot_stale_s, 2 * self.tick_s) \
            if rs is not None else True
        stale = stale or any(w in str(err or "") for w in LINK_REFUSALS)
        if rs is None or not rs.connected or stale:
            if "connection_lost" not in self.pause_reasons:
                self._event("connection_lost", connected=None if rs is None else rs.connected,
                            reading_age_s=None if rs is None else round(self.now_s - rs.t_s, 3))
            self.pause_reasons.add("connection_lost")
            self.link_ok = False
            self._fresh_since = None
            return True
        if rs.protective_stop or rs.emergency_stop or not rs.program_running:
            self._watch_safety(rs)
            return True
        return False

    def _run_motion(self, st: str, now: float) -> bool:
        if not self._watchdog(now):
            return False
        try:
            done = self.seq.tick(now)
        except (MotionFailed, DeviceError) as e:
            if self._robot_problem(e):
                self._update_pause()
            else:
                self._fault(f"motion failed: {e}")
            return False
        if not done:
            goal = self.seq.goal_m
            if goal and goal is not self._goal_src:
                self._goal_src = goal
                self.g_r = np.array(goal, dtype=float)
            return False
        if st == "homing":
            return self._send("homed", "home reached")
        if st == "picking":
            return self._send("picked", "item gripped")
        cause = f"placed in {self.box_names[self.decision.action]}"
        self._finish_task(now)
        return self._send("placed", cause)

    def _watchdog(self, now: float) -> bool:
        step = self.seq.current
        if step is None or step.kind is not StepKind.MOVE or self.rs is None:
            self._watch = None
            return True
        key = (self._seq_gen, self.seq.index)
        w = self._watch
        if w is None or w.key != key:
            rc = self.cfg.robot
            dist = float(np.linalg.norm(np.asarray(step.pose[:3]) - self.rs.x_r_m))
            nominal = dist / rc.speed_mps + 2.0 * rc.speed_mps / rc.accel_mps2
            self._watch = _Watch(key, step.label, now, nominal)
            return True
        st = self.settings
        w.progress_s += self.tick_s * min(1.0, max(0.0, self.rs.speed_scaling_combined))
        limit = st.motion_timeout_factor * w.nominal_s + st.motion_timeout_margin_s
        if w.progress_s > limit:
            self._fault(f"motion timeout: {w.label} not done after {w.progress_s:.1f} s of "
                        f"progress time (nominal {w.nominal_s:.1f} s, limit {limit:.1f} s)")
            return False
        if now - w.started_s > st.motion_timeout_max_s:
            self._fault(f"motion timeout: {w.label} not done after {now - w.started_s:.0f} s "
                        f"(motion_timeout_max_s {st.motion_timeout_max_s:.0f} s)")
            return False
        return True

    def _run_selecting(self) -> bool:
        if self.decision is None:
            try:
                d = self._poll_decision()
            except (StreamDivergence, StreamEnd):  # a replay's, not the policy's
                raise
            except Exception as e:
                self._fault(f"policy {self._wrapped.name} failed: {type(e).__name__}: {e}\n"
                            + "".join(traceback.format_exception_only(e)).strip())
                return False
            if d is None:
                if not self.planner.pending:
                    self._start_decision()
                return False
            if d.action not in self.boxes.available():
                self._fault(f"policy {self._wrapped.name} chose box {d.action}, which cannot "
                            "take an item")
                return False
            avail = self.boxes.available()
            # the probability of each box under the policy and its exploration share in force
            # (runtime/collect.py decision_record: the log off-policy evaluation reads)
            eps = 0.0 if self.explore is None else self.explore.epsilon_in_force(avail,
                                                                                 self.now_s)
            probs = mixed_probabilities(policy_probabilities(self._wrapped, avail, d), eps)
            if self.explore is not None:  # the bounded exploration share
                d = self.explore.apply(d, avail, self.now_s)
            self.decision = self.last_decision = d
            scores = None if d.scores is None else [
                None if not np.isfinite(v) else round(float(v), 4) for v in d.scores]
            ctx = self._decision_ctx
            if ctx is None or ctx.available != avail:  # the boxes' state when it is taken
                ctx = self.context()
            self._event("decision", task=self.task, box_name=self.box_names[d.action],
                        scores=scores, human_fresh=self.x_h is not None, h_op=self.h_op,
                        context_t_s=round(self.planner.last_context_t_s, 3),
                        policy_wall_s=round(self.planner.last_wall_s, 4),
                        **decision_record(ctx, d, probs, self._wrapped.name, eps))
        return self._send("selected", f"{self._wrapped.name} chose "
                          f"{self.box_names[self.decision.action]}")

    def _run_box_wait(self, now: float) -> bool:
        if self._boxes_replaced_pressed or now + 1e-9 >= self._box_wait_until:
            cause = ("operator: boxes replaced" if self._boxes_replaced_pressed
                     else "box replacement time elapsed")
            self.boxes.replace_all()
            self._box_wait_until = math.inf
            self._boxes_replaced_pressed = False
            self._event("boxes_replaced", cause=cause)
            return self._send("boxes_replaced", cause)
        return False

    def _finish_task(self, now: float) -> None:
        d = self.decision
        assert d is not None
        self.boxes.place(d.action)
        self.tasks_done += 1
        mean_s = self._task_s_sum / self._task_s_n if self._task_s_n else 1.0
        t = TaskSummary(self.task, int(d.action), self._task_t0, now, self._pick_s, mean_s,
                        self._wrapped.name, str(d.info.get("fallback", "")))
        self.recent_tasks.append(t)
        self.exec_time_sum_s += t.exec_time_s
        self.scaling_sum += mean_s
        self._event("task_end", task=t.task, box=t.box, exec_time_s=round(t.exec_time_s, 3),
                    pick_s=round(t.pick_s, 3), place_s=round(t.exec_time_s - t.pick_s, 3),
                    scaling_mean=round(mean_s, 4), policy=t.policy, fallback=t.fallback)
        if self.fit is not None:
            self._check_fit(place_end_s=now)
        self.decision = None
