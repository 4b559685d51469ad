"""The 10 Hz tick phase-locked to the camera's frames (runtime/controller/phase.py): the frame
model fitted from the estimates' timing, the tick's plan (bounded steps, bounded offset,
slips on a drifting camera clock), and the lock's wiring to a tracker (a fake with the three
methods: the worker process itself is run by tests/controller/test_realtime_cell.py). Pure
functions of given times: nothing here depends on how fast the machine is."""

from __future__ import annotations

import random
from types import SimpleNamespace

import pytest

from runtime.controller.phase import (
    FrameModel,
    PhaseLock,
    PhaseLockConfig,
    fit_frames,
    plan_tick,
)
from runtime.controller.settings import ControllerSettings

P = 1.0 / 30.0
DT = 0.1


def frames(n: int, *, t0: float = 100.0, period: float = P, latency: float = 0.025,
           every: int = 3, first: int = 0, seed: int = 1) -> list[tuple[int, float, float]]:
    """(frame number, arrival, estimate here) of ``n`` estimates, one per ``every`` frames;
    arrivals jitter by up to 2 ms, latencies by up to 5 ms."""
    rnd = random.Random(seed)
    out = []
    for i in range(n):
        k = first + i * every
        arrival = t0 + k * period + rnd.uniform(0.0, 0.002)
        out.append((k, arrival, arrival + latency + rnd.uniform(0.0, 0.005)))
    return out


def test_the_frame_model_is_recovered_from_the_estimates() -> None:
    s = frames(30)
    m = fit_frames(s)
    assert m is not None
    assert m.period_s == pytest.approx(P, abs=1e-4)
    k_last = s[-1][0]
    assert m.phase_s == pytest.approx(100.0 + k_last * P, abs=0.002)  # the newest frame's
    assert 0.025 <= m.latency_s <= 0.032  # a high quantile of the latency (+ jitter)
    assert m.newest_s == max(e for _, _, e in s)


def test_a_frame_delivered_late_does_not_move_the_phase() -> None:
    s = frames(30)
    k, a, e = s[10]
    s[10] = (k, a + 0.03, e + 0.03)  # the reader thread was descheduled for that one
    m, m0 = fit_frames(s), fit_frames(frames(30))
    assert m is not None and m0 is not None
    assert abs(m.phase_s - m0.phase_s) < 0.0015


def test_too_few_estimates_or_no_camera_gives_no_model() -> None:
    assert fit_frames([]) is None
    assert fit_frames(frames(5)) is None  # fewer than 6
    assert fit_frames(frames(8, every=1)) is None  # span of 7 frames only
    assert fit_frames(frames(30, period=0.5)) is None  # 2 fps: not a camera's period
    same = [(1, 100.0 + i * 0.01, 100.03 + i * 0.01) for i in range(10)]
    assert fit_frames(same) is None  # one frame number: no period


def test_a_restart_of_the_frame_numbers_uses_the_frames_after_it() -> None:
    old = frames(20, first=500)
    new = frames(12, t0=200.0, first=0)  # the camera reconnected: numbers from 0 again
    m = fit_frames(old + new)
    assert m is not None
    assert m.phase_s == pytest.approx(200.0 + new[-1][0] * P, abs=0.002)
    assert fit_frames(old + new[:4]) is None  # too few since the restart


def test_a_looping_recordings_next_pass_uses_the_frames_after_it() -> None:
    # the numbers go on (+60) but the frames of the new pass come 3.8 periods after the last
    old = frames(30, first=3000)
    t_next = old[-1][1] + 3.8 * P
    new = [(k + 60, t_next + (k - old[-1][0] - 1) * P, t_next + (k - old[-1][0] - 1) * P
            + 0.027) for k in range(old[-1][0] + 1, old[-1][0] + 1 + 24, 3)]
    m = fit_frames(old + new)
    assert m is not None and m.period_s == pytest.approx(P, rel=1e-6)
    assert m.phase_s == pytest.approx(new[-1][1], abs=1e-6)  # the new pass's clock
    assert fit_frames(old + new[:3]) is None  # too few since the break
    # a frame that reached the PC 40 ms late (1.2 periods) is no break: all 30 count
    late = [(n, t + (0.04 if i == 15 else 0.0), e) for i, (n, t, e) in enumerate(old)]
    m = fit_frames(late)
    assert m is not None and m.phase_s == pytest.approx(old[-1][1], abs=0.002)


def model(phase: float = 100.0, latency: float = 0.027, period: float = P) -> FrameModel:
    return FrameModel(period_s=period, phase_s=phase, latency_s=latency, newest_s=phase)


def run_plans(m, n: int, cfg: PhaseLockConfig, grid0: float = 100.0):
    off, plans = 0.0, []
    for i in range(n):
        p = plan_tick(grid0 + i * DT, off, m if not callable(m) else m(i), cfg)
        off = p.offset_s
        plans.append(p)
    return plans


def test_without_a_model_the_plain_schedule() -> None:
    p = plan_tick(100.0, 0.0, None, PhaseLockConfig())
    assert (p.due_s, p.offset_s, p.after_s) == (100.0, 0.0, None)


def test_the_tick_slews_onto_the_frames_ready_time_in_bounded_steps() -> None:
    cfg = PhaseLockConfig()
    m = model(phase=100.0 + 0.011)  # ready at 100.011 + 0.027 + k/30 (+ margin)
    plans = run_plans(m, 60, cfg)
    starts = [p.due_s for p in plans]
    periods = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    assert all(DT - cfg.max_step_s - 1e-9 <= d <= DT + cfg.max_step_s + 1e-9 for d in periods)
    assert all(abs(p.offset_s) <= cfg.max_offset_s + 1e-12 for p in plans)
    last = plans[-1]
    k = round((last.due_s - m.ready_at(0, cfg.margin_s)) / P)
    assert last.due_s == pytest.approx(m.ready_at(k, cfg.margin_s), abs=1e-9)  # locked
    assert abs(periods[-1] - DT) < 1e-9  # and then the plain period
    # the frame it wants: the newest whose estimate is expected by its start (+ the wait)
    j = next(j for j in range(-10, 1000) if m.phase_s + j * P > last.after_s)
    assert m.ready_at(j, cfg.margin_s) <= last.due_s + cfg.wait_s + 1e-9
    assert m.ready_at(j + 1, cfg.margin_s) > last.due_s + cfg.wait_s
    assert not any(p.slipped for p in plans)


def test_a_drifting_camera_clock_slips_a_frame_and_stays_within_the_bound() -> None:
    cfg = PhaseLockConfig()
    m = model(period=P * 1.002)  # the camera runs 0.2% slow against the PC's clock
    plans = run_plans(m, 3000, cfg)  # 5 min of ticks: the frames drift by 0.6 s
    starts = [p.due_s for p in plans]
    periods = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    assert all(DT - cfg.max_step_s - 1e-9 <= d <= DT + cfg.max_step_s + 1e-9 for d in periods)
    assert all(abs(p.offset_s) <= cfg.max_offset_s + 1e-12 for p in plans)
    assert sum(p.slipped for p in plans) > 0
    # most of the time it is locked: the start within 1 ms of a ready time
    locked = 0
    for p in plans:
        k = round((p.due_s - m.ready_at(0, cfg.margin_s)) / m.period_s)
        locked += abs(p.due_s - m.ready_at(k, cfg.margin_s)) < 0.001
    assert locked > 0.8 * len(plans)


class FakeTracker:
    def __init__(self, timing, arrive: bool = True) -> None:
        self.timing, self.arrive = timing, arrive
        self.planned: list[tuple[float, float]] = []
        self.waited: list[tuple[float, float]] = []

    def frame_timing(self):
        return list(self.timing)

    def plan_read(self, due_s: float, after_s: float) -> None:
        self.planned.append((due_s, after_s))

    def wait_estimate(self, after_s: float, until_s: float) -> bool:
        self.waited.append((after_s, until_s))
        return self.arrive


def controller(tracker, realtime: bool = True, **settings):
    return SimpleNamespace(backend=SimpleNamespace(realtime=realtime), tracker=tracker,
                           settings=ControllerSettings(**settings))


def test_the_lock_is_used_only_in_real_time_with_a_tracker_that_supports_it() -> None:
    t = FakeTracker(frames(30))
    assert PhaseLock.for_controller(controller(t)) is not None
    assert PhaseLock.for_controller(controller(SimpleNamespace(inner=t))) is not None  # a tap
    assert PhaseLock.for_controller(controller(t, realtime=False)) is None
    assert PhaseLock.for_controller(controller(t, phase_lock=False)) is None
    assert PhaseLock.for_controller(controller(SimpleNamespace(read_latest=lambda: None))) \
        is None
    lock = PhaseLock.for_controller(controller(t, phase_lock_wait_s=0.0))
    assert lock is not None and lock.cfg.wait_s == 0.0
    lock = PhaseLock.for_controller(controller(t, phase_lock_quantile=0.5))
    assert lock.cfg.quantile == 0.5 and lock.cfg.wait_s == 0.015  # the station's, and default


def test_the_lock_tells_the_tracker_its_frame_and_waits_for_it() -> None:
    s = frames(30)
    t = FakeTracker(s)
    lock = PhaseLock(t)
    newest = s[-1][2]
    p = lock.plan(newest + 0.05, now_s=newest + 0.01)
    assert t.planned == [(p.due_s, p.after_s)] and lock.plans == 1
    assert lock.wait(p) >= 0.0
    assert t.waited == [(p.after_s, p.due_s + lock.cfg.wait_s)]
    assert lock.locked == 1 and lock.waits_timed_out == 0
    t.arrive = False
    lock.wait(p)
    assert lock.waits_timed_out == 1
    f = lock.figures()
    assert f["plans"] == 1 and f["estimate_in_time"] == 1 and f["waits_timed_out"] == 1
    assert f["frame_period_ms"] == pytest.approx(1000.0 * P, abs=0.1)


def test_no_recent_estimates_no_plan() -> None:
    s = frames(30)
    t = FakeTracker(s)
    lock = PhaseLock(t)
    p = lock.plan(s[-1][2] + 2.0, now_s=s[-1][2] + 2.0)  # the worker went quiet 2 s ago
    assert p.after_s is None and t.planned == [] and lock.model is None
    assert lock.wait(p) == 0.0 and t.waited == []


# ----------------------------------------------------------------- the loop, in virtual time

F0, LAT = 0.0123, 0.027  # frames arrive at F0 + k * P; each estimate is in LAT later


class VirtualClock:
    def __init__(self) -> None:
        self.t = 50.0

    def now_s(self) -> float:
        return self.t

    def sleep_until(self, t_s: float) -> None:
        self.t = max(self.t, t_s)


class VirtualTracker(FakeTracker):
    """A worker processing one frame in three at 30 fps, each estimate LAT after its frame;
    waiting for an estimate advances the virtual clock."""

    def __init__(self, clock: VirtualClock) -> None:
        super().__init__([])
        self.clock = clock

    def frame_timing(self):
        kmax = int((self.clock.t - F0 - LAT) // P)
        kmax -= kmax % 3
        return [(k, F0 + k * P, F0 + k * P + LAT) for k in range(kmax - 87, kmax + 1, 3)]

    def wait_estimate(self, after_s: float, until_s: float) -> bool:
        self.waited.append((after_s, until_s))
        k = int(-(-(after_s - F0) // P))  # the first frame arriving at or after after_s
        ready = F0 + k * P + LAT
        if ready <= until_s:
            self.clock.t = max(self.clock.t, ready)
            return True
        self.clock.t = max(self.clock.t, until_s)
        return False


class LoopController:
    def __init__(self, n: int, late_at: tuple[int, ...] = (), **settings) -> None:
        self.clock = VirtualClock()
        self.tracker = VirtualTracker(self.clock)
        self.backend = SimpleNamespace(realtime=True)
        self.settings = ControllerSettings(**settings)
        self.tick_s, self.n, self.late_at = DT, n, late_at
        self.finished, self.state, self.starts = False, "running", []

    def tick(self) -> None:
        self.starts.append(self.clock.t)
        if len(self.starts) in self.late_at:
            self.clock.t += 0.25  # this tick takes 2.5 ticks: the next one restarts the grid
        self.finished = len(self.starts) >= self.n

    def command(self, *_a) -> None:
        pass

    def abort(self, _e) -> None:
        pass


def ages(starts: list[float]) -> list[float]:
    """The newest estimate's age at each tick (from its frame's arrival)."""
    out = []
    for t in starts:
        k = int((t + 1e-9 - F0 - LAT) // P)
        out.append(t - (F0 + k * P))
    return out


def test_the_loop_locks_its_ticks_onto_the_frames(monkeypatch) -> None:
    from runtime.controller import phase
    from runtime.controller.loop import run_loop

    ctl = LoopController(400, late_at=(150, 300))
    monkeypatch.setattr(phase, "_now", ctl.clock.now_s)
    res = run_loop(ctl)
    assert res.ticks == 400 and res.overruns == 2
    cfg = PhaseLockConfig()
    assert len(ctl.tracker.planned) >= 390  # the worker told which frame, at nearly every tick
    a = ages(ctl.starts)
    settled = [i for i in range(30, 400) if not any(0 <= i - j < 15 for j in (149, 299))]
    for i in settled:  # locked: the tick starts just after its frame's estimate is in
        assert LAT - 1e-6 <= a[i] <= LAT + cfg.margin_s + 1e-6, (i, a[i])
    d = [b - x for x, b in zip(ctl.starts, ctl.starts[1:], strict=False)]
    for i in settled[:-1]:
        assert DT - cfg.max_step_s - 1e-9 <= d[i] <= DT + cfg.max_step_s + 1e-9, (i, d[i])

    plain = LoopController(400, late_at=(150, 300), phase_lock=False)
    monkeypatch.setattr(phase, "_now", plain.clock.now_s)
    run_loop(plain)
    assert plain.tracker.planned == []
    b = ages(plain.starts)
    assert max(b[i] for i in settled) > LAT + 0.02  # the plain schedule's phase is arbitrary
