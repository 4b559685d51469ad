"""The cell controller: joins the robot, the human tracker, the operator buttons, the recorder
and the scheduler, one non-blocking tick at a time.

:class:`CellController` is the listener of :class:`~runtime.controller.machine.CellMachine`:
it holds the guards (side-effect-free predicates) and the transition actions, and its
:meth:`CellController.tick` reads the devices and sends the machine its events. The same code
runs the simulated cell in virtual time and the hardware in real time; what differs is only
the backend (``runtime.backends``): its clock, and whether blocking device calls (reconnect,
a Monte Carlo decision) go to a worker thread.

One tick, in order (phases 1, 3, 4 and 5 in their own modules, mixins of
:class:`CellController`: ``runtime/controller/link.py``, ``runtime/controller/operator.py``,
``runtime/controller/activities.py`` and ``runtime/controller/report.py``):

1. read the robot; watch the link (lost: pause, reconnect, resume only after ``fresh_s`` of
   fresh, advancing readings) and the safety state (protective or emergency stop, program not
   running: pause until the robot reports the stop cleared *and* the operator acknowledges);
2. read the human tracker; a missing or stale estimate (older than
   ``scheduler.stale_human_s``) raises a warning and reaches the policy as ``x_h=None``
   (see "Conservative fallback" below);
3. take button presses (an operation button sets the current human operation h_op, hence
   g_h = mu[h_op]) and commands (start, pause, resume/ack, stop, finish, boxes_replaced);
4. run the current state's activity (advance the motion sequence, poll the decision...);
   several zero-time steps can happen in one tick (the end of a pick, the decision, the first
   place move);
5. record the 10 Hz sample when in a recording state; keep the status the HMI reads.

Conservative fallback without a fresh human estimate: the policy is asked with ``x_h=None``
and the current operation ``h_op`` (policies that support it use the operation's learned goal
mean instead of a measurement). If the policy cannot decide without the estimate (it raises),
the controller decides by the *furthest from the goal* rule: the available box furthest from
the current operation's goal mean (the model's goal table, else the scenario's nominal
areas); with no operation known, the box whose nearest area is furthest (max-min distance).
Such decisions carry ``info["fallback"]``, are recorded, and the HMI shows the warning.

Motion watchdog: a move faults when its *progress time*, the integral over time of the speed
scaling the robot reports, exceeds ``motion_timeout_factor`` x its nominal duration +
``motion_timeout_margin_s``. Time during which the safety system holds the robot (s = 0, the
human is close) does not count; a robot that reports s > 0 and does not arrive does.
Independently, a move that lasts ``motion_timeout_max_s`` faults.

Recording: every 0.1 s (10 Hz) in picking, selecting, placing and waiting_for_boxes, one row
through ``DatasetWriter.sample`` (flushed per row), and every event (transitions with their
cause, buttons, decisions, task ends, faults, warnings) through ``DatasetWriter.event``. Each
continuous span of recording states gets its own ``run`` id, so learning targets never bridge
a pause. Nothing is kept in memory without a bound (a shift can last days).
"""

from __future__ import annotations

import logging
import math
import threading
import traceback
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from statemachine.exceptions import TransitionNotAllowed

from drivers.base import DeviceError, RobotState
from runtime.controller.activities import ActivityPhase, TaskSummary, _Watch
from runtime.controller.fitcheck import FitCheckPhase
from runtime.controller.link import LinkPhase
from runtime.controller.machine import ACTIVE_STATES, MOTION_STATES, RECORDING_STATES, CellMachine
from runtime.controller.operator import OperatorPhase
from runtime.controller.planner import DecisionRunner
from runtime.controller.report import ReportPhase
from runtime.controller.settings import COMMAND_BUTTONS, ControllerSettings
from runtime.controller.timing import TickTiming
from runtime.learning.features import HumanHistory
from runtime.scheduling.base import BoxState, Decision, DecisionContext, GoalTable, Policy
from runtime.tasks import CellGeometry, Sequencer, Step, StepKind

log = logging.getLogger("hrc_cell.controller")

SAMPLE_PERIOD_S = 0.1  # the learning dataset is sampled at 10 Hz


class ControllerError(RuntimeError):
    """A programming or configuration error of the controller (not a cell fault)."""


@dataclass
class _Staged:
    policy: Policy
    model: Any
    mode: str
    label: str
    trial: dict | None = None  # {"places", "margin", "min_z"}: a swap trial (fitcheck.py)


def _spec(st: _Staged) -> dict:
    """A staged switch as data: the policy's name, the model's directory (None: no model, or
    one not loaded from a directory), the mode and the label (and its trial, when it has one:
    a replay runs the same trial)."""
    path = getattr(st.model, "path", None) if st.model is not None else None
    spec = {"policy": getattr(st.policy, "name", type(st.policy).__name__),
            "model": None if path is None else str(path), "mode": st.mode, "label": st.label}
    if st.trial:
        spec["trial"] = dict(st.trial)
    return spec


class FallbackPolicy:
    """Wraps a policy with the conservative fallback for a missing human estimate (module doc).

    It is what the controller calls; ``name`` and ``decide_at`` are the wrapped policy's."""

    def __init__(self, policy: Policy, goal_mu: np.ndarray) -> None:
        self.policy = policy
        self.goal_mu = np.asarray(goal_mu, dtype=float)
        self.name = getattr(policy, "name", type(policy).__name__)
        self.decide_at = getattr(policy, "decide_at", "end_of_pick")

    def select(self, ctx: DecisionContext) -> Decision:
        if ctx.x_h is not None:
            return self.policy.select(ctx)
        try:
            d = self.policy.select(ctx)
        except Exception as e:  # the policy cannot decide without x_h: fall back
            d = furthest_from_goal(ctx, self.goal_mu)
            d.info["fallback"] = f"furthest from goal ({type(e).__name__}: {e})"
            return d
        d.info.setdefault("human", "no fresh estimate")
        return d


def furthest_from_goal(ctx: DecisionContext, goal_mu: np.ndarray) -> Decision:
    """The available box furthest from the current operation's goal; with no operation known,
    the box whose nearest goal is furthest."""
    avail = ctx.available
    if not avail:
        raise ControllerError("no placing box can take an item (all full)")
    g = ctx.action_goals[avail]
    if ctx.h_op is not None and 0 <= ctx.h_op < len(goal_mu):
        score = np.linalg.norm(g - goal_mu[ctx.h_op], axis=1)
    else:
        score = np.linalg.norm(g[:, None, :] - goal_mu[None, :, :], axis=2).min(axis=1)
    return Decision(avail[int(np.argmax(score))])


class CellController(LinkPhase, OperatorPhase, ActivityPhase, ReportPhase, FitCheckPhase):
    """Runs the cell. ``backend`` is a :class:`runtime.backends.Backend` (robot, tracker,
    buttons, clock, ``realtime``); ``policy`` a :class:`runtime.scheduling.base.Policy`;
    ``recorder`` a :class:`runtime.dataset.DatasetWriter` or None.

    Thread safety: :meth:`tick` runs on one thread (the loop). :meth:`command`,
    :meth:`stage_policy` and :meth:`snapshot` may be called from any thread (HMI)."""

    def __init__(self, cfg, backend, policy: Policy, *, mode: str = "collect", model: Any = None,
                 recorder=None, settings: ControllerSettings | None = None,
                 max_tasks: int | None = None, initial_op: int | None = None,
                 box_replacement: str | None = None, history_len: int = 600,
                 explore: Any = None) -> None:
        if mode not in ("collect", "execute"):
            raise ControllerError(f"mode must be 'collect' or 'execute', got {mode!r}")
        self.cfg = cfg
        self.backend = backend
        self.robot = backend.robot
        self.tracker = backend.tracker
        self.buttons = backend.buttons
        self.clock = backend.clock
        self.settings = settings or ControllerSettings()
        st = self.settings
        self.tick_s = st.tick_s or cfg.dt_s
        self.sample_every = max(1, round(SAMPLE_PERIOD_S / self.tick_s))
        self.recorder = recorder
        self.max_tasks = max_tasks
        self.box_replacement = box_replacement or st.box_replacement or "button"
        self.geo = CellGeometry(cfg.robot)
        self.boxes = BoxState.from_config(cfg)
        self.seq = Sequencer(self.robot, cfg.robot.speed_mps, cfg.robot.accel_mps2,
                             move_timeout_s=math.inf)
        self.planner = DecisionRunner(threaded=bool(backend.realtime))
        self.button_ops = {a.button: j for j, a in enumerate(cfg.human.areas)}
        self.op_names = [a.name for a in cfg.human.areas]
        self.box_names = [b.name for b in cfg.robot.boxes]
        self._lock = threading.RLock()
        self._commands: deque[tuple[str, str]] = deque()
        self._staged: _Staged | None = None
        self.mode = mode
        self.policy: Policy = policy
        self.model = model
        self.goal_table = self._goal_table_of(model)
        self._wrapped = FallbackPolicy(policy, self.goal_table.mu)
        self.fit = self._fit_monitor(model)  # is the model still right about this cell?
        # continuous learning (runtime/learning/learner.py, which takes the events through
        # event_listeners): the exploration share applied to each decision taken, and the
        # learner whose status the HMI shows
        self.explore = explore  # runtime.scheduling.explore.Exploration or None
        self._decision_ctx: DecisionContext | None = None  # the last decision's state
        self.learning: Any = None
        # builds (policy, model) from a switch as data (see _spec): set by the session, used
        # when a replay meets a policy switch in its recording
        self.policy_loader: Any = None
        # world as observed
        self.now_s = self.clock.now_s()
        self.rs: RobotState | None = None
        self.x_h: np.ndarray | None = None
        self.h_op: int | None = initial_op
        self.h_op_since_s: float | None = None  # when h_op began (None: before the first press)
        self.g_r = self.geo.pick.copy()
        # safety and link
        self.pause_reasons: set[str] = set()
        self.link_ok = False
        self.robot_healthy = False
        self._prev_robot_t: float | None = None
        self._fresh_since: float | None = None
        self._reconnect_at = -math.inf
        self._jobs: dict[str, threading.Thread] = {}  # background jobs (real time), by name
        self._reconnect_result: str | None = None
        self._acked = False
        self._recovery_result: str | None = None
        self._clear_cause = ""
        self.resume_to: str | None = None
        self.fault_reason: str | None = None
        self.warnings: dict[str, str] = {}
        # task progress
        self.task = -1  # index of the current task
        self.tasks_done = 0
        self.finish_requested = False
        self.decision: Decision | None = None
        self.last_decision: Decision | None = None
        self._task_t0 = 0.0
        self._pick_s = 0.0
        self._task_s_sum = 0.0
        self._task_s_n = 0
        self._box_wait_until = math.inf
        self._boxes_replaced_pressed = False
        self._seq_gen = 0
        self._watch: _Watch | None = None
        self._autostart = st.autostart
        self._poll_robot_events = getattr(self.robot, "poll_events", None)
        self._goal_src: tuple | None = None
        # recording
        self.samples = 0
        self._rec_tick = 0
        self.ticks = 0
        self.timing = TickTiming(bool(backend.realtime), cfg.scheduler.stale_human_s)
        self.cpu_watch: Any = None  # runtime.controller.cpuwatch.CpuWatch (real-time session)
        # bounded views for the HMI
        self.history: deque[tuple[float, float]] = deque(maxlen=history_len)
        self.human_track = HumanHistory(0.1)  # the recorded 10 Hz x_h (velocity feature)
        self.transitions: deque[dict] = deque(maxlen=50)
        self.recent_events: deque[dict] = deque(maxlen=100)
        self.recent_tasks: deque[TaskSummary] = deque(maxlen=50)
        self.exec_time_sum_s = 0.0
        self.scaling_sum = 0.0
        # called with every event record (the live views and the session file's channels)
        self.event_listeners: list = []
        self.machine = CellMachine(listeners=[self])

    # ------------------------------------------------------------------ small helpers
    @property
    def state(self) -> str:
        return self.machine.current_state_value

    @property
    def finished(self) -> bool:
        return self.state == "stopped"

    def _goal_table_of(self, model: Any) -> GoalTable:
        gt = getattr(model, "goal_table", None) if model is not None else None
        if gt is not None:
            return gt
        mu, sigma = self.cfg.nominal_goal_table()
        return GoalTable(tuple(a.button for a in self.cfg.human.areas), mu, sigma)

    def _event(self, kind: str, **data: Any) -> None:
        rec = {"t_s": round(self.now_s, 3), "kind": kind, **data}
        self.recent_events.append(rec)
        for listener in self.event_listeners:
            listener(rec)
        log.info("%s %s", kind, data)
        if self.recorder is not None:
            self.recorder.event(self.now_s, kind, **data)

    def _send(self, event: str, cause: str) -> bool:
        try:
            self.machine.send(event, cause=cause)
            return True
        except TransitionNotAllowed:
            return False

    def _warn(self, key: str, text: str | None) -> None:
        """Set (text) or clear (None) a warning; records the change only."""
        old = self.warnings.get(key)
        if text is None:
            if old is not None:
                del self.warnings[key]
                self._event("warning_cleared", warning=key)
        elif old != text:
            self.warnings[key] = text
            self._event("warning", warning=key, text=text)

    def _stop_robot(self) -> None:
        try:
            self.robot.stop()
        except Exception as e:  # a disconnected robot cannot be told; it stops on its own
            log.warning("robot.stop() failed: %s", e)

    # ------------------------------------------------------------------ thread-safe API
    def command(self, name: str, source: str = "api") -> None:
        """Queue an operator command (any thread): one of ``COMMAND_BUTTONS``."""
        if name not in COMMAND_BUTTONS:
            raise ValueError(f"unknown command {name!r}; known: {', '.join(COMMAND_BUTTONS)}")
        self._commands.append((name, source))

    def stage_policy(self, policy: Policy, model: Any = None, mode: str | None = None,
                     label: str = "", trial: dict | None = None) -> None:
        """Switch policy (and model) at the next task boundary, without a restart (any thread).
        The caller builds the policy and loads the model, off the tick thread. ``trial``
        ({"places", "margin", "min_z"}): the model swapped out predicts beside the new one
        until that many place motions are in (runtime/learning/trial.py)."""
        with self._lock:
            self._staged = _Staged(policy, model, mode or self.mode,
                                   label or getattr(policy, "name", "?"), trial)

    # ------------------------------------------------------------------ guards
    def robot_ready(self) -> bool:
        return self.link_ok and self.robot_healthy and not self.pause_reasons

    def decision_ready(self) -> bool:
        return self.decision is not None

    def shift_complete(self) -> bool:
        return self.finish_requested or (
            self.max_tasks is not None and self.tasks_done >= self.max_tasks)

    def boxes_all_full(self) -> bool:
        return self.cfg.variant == 2 and self.boxes.all_full

    def pause_cleared(self) -> bool:
        return not self.pause_reasons and self.link_ok and self.robot_healthy

    def paused_homing(self) -> bool:
        return self.resume_to == "homing"

    def paused_picking(self) -> bool:
        return self.resume_to == "picking"

    def paused_selecting(self) -> bool:
        return self.resume_to == "selecting"

    def paused_placing(self) -> bool:
        return self.resume_to == "placing"

    def paused_waiting_for_boxes(self) -> bool:
        return self.resume_to == "waiting_for_boxes"

    # ------------------------------------------------------------------ transition actions
    def _start_steps(self, steps: list[Step]) -> None:
        self._seq_gen += 1
        self._watch = None
        self.seq.start(steps, self.now_s)

    def begin_homing(self) -> None:
        self._apply_staged()
        self.g_r = np.array(self.cfg.robot.home_position_m, dtype=float)
        self._start_steps([Step(StepKind.MOVE, "home", self.geo.home_pose())])

    def begin_task(self) -> None:
        self._apply_staged()
        self.task += 1
        self._task_t0 = self.now_s
        self._task_s_sum, self._task_s_n = 0.0, 0
        self.decision = None
        self.planner.cancel()
        self.g_r = self.geo.pick.copy()
        self._start_steps(self.geo.pick_steps())
        self._event("task_start", task=self.task, policy=self._wrapped.name,
                    fill=self.boxes.fill.tolist())
        if self._wrapped.decide_at == "start_of_pick":
            self._start_decision()

    def begin_selection(self) -> None:
        self._pick_s = self.now_s - self._task_t0
        self.g_r = self.geo.pick.copy()  # the robot waits above the pick point
        if self.decision is None and not self.planner.pending:
            self._start_decision()

    def begin_place(self) -> None:
        d = self.decision
        assert d is not None  # guarded by decision_ready
        self.g_r = self.geo.boxes[d.action].copy()
        self._start_steps(self.geo.place_steps(d.action))
        if self.fit is not None and self.rs is not None:
            ctx = self.context()
            self._fit_decision(int(d.action), ctx.v_h, ctx.h_op_elapsed_s)

    def begin_box_wait(self) -> None:
        self.g_r = self.geo.pick.copy()
        self._boxes_replaced_pressed = False
        self._box_wait_until = (self.now_s + self.cfg.box_replace_s
                                if self.box_replacement == "timer" else math.inf)
        self._event("boxes_full", replacement=self.box_replacement)

    def resume_motion(self) -> None:
        self._seq_gen += 1
        self._watch = None
        self.seq.restart_current(self.now_s)

    def resume_selection(self) -> None:
        if self.decision is None and not self.planner.pending:
            self._start_decision()

    # entry actions
    def on_enter_paused(self, source) -> None:
        self.resume_to = source.id
        if source.id in MOTION_STATES and self.link_ok:
            self._stop_robot()
        if source.id in ("picking", "selecting"):
            # the world changes during a pause: decide again afterwards
            self.planner.cancel()
            self.decision = None

    def on_enter_faulted(self) -> None:
        self._stop_robot()
        self.planner.cancel()
        self.decision = None

    def on_enter_stopped(self) -> None:
        if self.seq.current is not None:
            self._stop_robot()
        self.planner.cancel()

    def after_transition(self, event, source, target, cause: str = "") -> None:
        name = getattr(event, "id", None) or str(event)
        rec = {"t_s": round(self.now_s, 3), "event": name, "from": source.id, "to": target.id,
               "cause": cause}
        self.transitions.append(rec)
        self._event("transition", **{k: v for k, v in rec.items() if k != "t_s"})
        if target.id in RECORDING_STATES and source.id not in RECORDING_STATES:
            self._rec_tick = 0
            if self.recorder is not None:
                self.recorder.new_run()
            if self.fit is not None:
                self._fit_new_run()

    # ------------------------------------------------------------------ policies
    def _apply_staged(self) -> None:
        with self._lock:
            staged, self._staged = self._staged, None
        streams = getattr(self.backend, "streams", None)
        if streams is not None:  # recorded; or replayed: the switch the recording made
            spec = streams.staged(lambda: None if staged is None else _spec(staged))
            if spec is not None and (staged is None or _spec(staged) != spec):
                if self.policy_loader is None:
                    raise RuntimeError("a recorded policy switch needs the controller's "
                                       "policy_loader")
                policy, model = self.policy_loader(spec)
                staged = _Staged(policy, model, spec["mode"], spec["label"], spec.get("trial"))
        if staged is None:
            return
        swapped_out = self.model
        self.policy, self.model, self.mode = staged.policy, staged.model, staged.mode
        self.goal_table = self._goal_table_of(staged.model)
        self.fit = self._fit_monitor(staged.model)
        self._warn("model", None)
        self._wrapped = FallbackPolicy(staged.policy, self.goal_table.mu)
        self._event("policy_switched", policy=self._wrapped.name, mode=self.mode,
                    label=staged.label, decide_at=self._wrapped.decide_at)
        self._start_trial(swapped_out, staged.label, staged.trial)

    def context(self) -> DecisionContext:
        """What the policy sees now (copies, so a planning thread is never disturbed)."""
        x_r = self.rs.x_r_m.copy() if self.rs is not None else self.geo.pick.copy()
        return DecisionContext(
            t_s=self.now_s, x_r=x_r, x_h=None if self.x_h is None else self.x_h.copy(),
            h_op=self.h_op, boxes=self.boxes.copy(), action_goals=self.geo.boxes,
            pick_m=self.geo.pick,
            h_op_elapsed_s=None if self.h_op_since_s is None else self.now_s - self.h_op_since_s,
            v_h=self.human_track.velocity_at(self.now_s, self.x_h))

    def _start_decision(self) -> None:
        ctx = self.context()
        streams = getattr(self.backend, "streams", None)  # a replay sets the rollout budget
        self._decision_ctx = ctx  # the state the decision record keeps
        self.planner.start(self._wrapped, ctx if streams is None
                           else streams.decision_context(ctx))

    def _poll_decision(self) -> Decision | None:
        streams = getattr(self.backend, "streams", None)  # recorded, or taken as recorded
        return self.planner.poll() if streams is None else streams.decision(self.planner)

    # ------------------------------------------------------------------ the tick
    def tick(self) -> None:
        """One control step; never blocks (blocking calls go to worker threads)."""
        with self._lock:
            self.now_s = now = self.clock.now_s()
            self.timing.start(now)
            self.ticks += 1
            rs = self._read_robot()
            self._watch_link(rs, now)
            if self.link_ok:
                self._watch_safety(rs)
            self._watch_human(now)
            self._take_buttons()
            self._take_commands()
            self._update_pause()
            self._run_state(now)
            self._record(now)
            self.timing.end(self)

    def _watch_human(self, now: float) -> None:
        try:
            est = self.tracker.read_latest()
        except DeviceError as e:
            est = None
            self._warn("human", f"human tracker failed: {e}")
        self.timing.human(est, now)
        fresh = (est is not None and est.ok
                 and now - est.t_s <= self.cfg.scheduler.stale_human_s)
        self.x_h = est.position_m if fresh else None
        if fresh:
            self._warn("human", None)
        elif est is not None:
            why = est.status.value if not est.ok else f"{now - est.t_s:.1f} s old"
            self._warn("human", f"no fresh human estimate ({why}): scheduling on the "
                       "operation's goal (conservative fallback)")

    # ------------------------------------------------------------------ background jobs
    # A reconnect or a recovery blocks on the robot: in real time it runs on its own thread
    # and the tick takes its result when it is there. A recorded session records the tick
    # that took it; a replay runs the job where its device call was recorded and gives the
    # result at that tick (drivers/streams/replay.py).
    def _start_job(self, name: str, fn) -> None:
        streams = getattr(self.backend, "streams", None)
        if streams is not None and streams.replaying:
            streams.start_job(name, fn)
        elif self.backend.realtime:
            t = self._jobs[name] = threading.Thread(target=fn, daemon=True, name=name)
            t.start()
        else:
            fn()

    def _job_alive(self, name: str) -> bool:
        streams = getattr(self.backend, "streams", None)
        if streams is not None and streams.replaying:
            return streams.job_alive(name)
        t = self._jobs.get(name)
        return t is not None and t.is_alive()

    def _job_result(self, name: str, attr: str) -> str | None:
        def take() -> str | None:
            v = getattr(self, attr)
            setattr(self, attr, None)
            return v

        streams = getattr(self.backend, "streams", None)
        return take() if streams is None else streams.taken(name, take)

    def _update_pause(self) -> None:
        st = self.state
        if st in ACTIVE_STATES and self.pause_reasons:
            self._send("pause", ",".join(sorted(self.pause_reasons)))
        elif st == "paused" and self.pause_cleared():
            self._send("resume", self._clear_cause or "cleared")

    # ------------------------------------------------------------------ crash
    def input_ended(self, reason: str) -> None:
        """Called by the loop when a replayed recording has no more input: nothing to stop,
        no fault; the replay ends where the recording does."""
        with self._lock:
            self.planner.cancel()
            self._event("input_ended", reason=reason, state=self.state, task=self.task)

    def abort(self, exc: BaseException) -> None:
        """Called by the loop when a tick raised: stop the robot, record what happened."""
        with self._lock:
            self._stop_robot()
            self._event("crash", error=f"{type(exc).__name__}: {exc}",
                        traceback="".join(traceback.format_exception(exc))[-4000:])
            self.fault_reason = f"crash: {type(exc).__name__}: {exc}"
            try:
                self._send("fault", self.fault_reason)
            except Exception:  # the machine itself may be what failed
                pass
