"""The tick loop: calls :meth:`CellController.tick` every ``tick_s`` on the backend's clock.

On hardware the clock is the wall clock and the loop sleeps between ticks (the ticks
themselves never block); a tick that starts late is not made up for (the next one is
scheduled from now, and ``overruns`` counts them). In the simulator ``clock.sleep_until``
advances the world, so the loop runs as fast as the CPU allows; ``pace`` > 0 slows it to
``pace`` x real time (1.0 to watch a simulated shift on the web page).

In real time with a camera tracker that supports it, each tick's start is phase-locked to the
camera's frames (:mod:`runtime.controller.phase`: the tick starts just after the estimate of
the newest frame is ready, at most a few ms a tick away from the plain schedule, and may wait
up to 15 ms for that estimate); ``[controller] phase_lock = false`` keeps the plain schedule.

If a tick raises, the loop stops the robot and records the crash through
:meth:`CellController.abort` and re-raises: every sample written before is already on disk.
The end of a replayed recording (:class:`drivers.streams.StreamEnd`) is not a crash: the loop
records it (:meth:`CellController.input_ended`) and returns.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from drivers.streams.errors import StreamEnd
from runtime.controller.phase import PhaseLock


@dataclass
class LoopResult:
    ticks: int
    virtual_s: float
    wall_s: float
    overruns: int
    final_state: str


def run_loop(controller, *, pace: float = 0.0, max_time_s: float | None = None,
             should_stop: Callable[[], bool] | None = None,
             on_tick: Callable[[], None] | None = None) -> LoopResult:
    """Tick until the machine is stopped, ``max_time_s`` of clock time has passed (then the
    controller is sent ``stop``), or ``should_stop()`` returns True (checked every tick)."""
    clock = controller.clock
    realtime = bool(controller.backend.realtime)
    dt = controller.tick_s
    t0 = clock.now_s()
    w0 = time.monotonic()
    anchor, k = t0, 0  # tick k is due at anchor + k * dt (no accumulated rounding)
    t_next = t0
    ticks = overruns = 0
    stop_sent = False
    timing = getattr(controller, "timing", None)  # runtime.controller.timing.TickTiming
    phase = PhaseLock.for_controller(controller) if realtime else None
    if timing is not None:
        timing.phase_lock = phase
    plan, waited = None, 0.0
    try:
        while not controller.finished:
            k += 1
            t_next = due = anchor + k * dt
            restarted = False
            if realtime:
                now = clock.now_s()
                if now > t_next + dt:  # late by more than a tick: start again from now
                    overruns += 1
                    # (with the phase lock, from now less its offset: the tick runs now, and
                    # the lock slews from there as from any tick, at most max_step_s a tick)
                    anchor, k = now - (0.0 if phase is None else phase.offset_s), 0
                    t_next = anchor
                    restarted = True
            grid = t_next  # the plain schedule's time for this tick
            if phase is not None:  # the start moved towards the camera's frames
                plan = phase.plan(grid)
                t_next = plan.due_s
            clock.sleep_until(t_next)
            if pace > 0 and not realtime:
                ahead = (t_next - t0) / pace - (time.monotonic() - w0)
                if ahead > 0:
                    time.sleep(ahead)
            if plan is not None:
                waited = phase.wait(plan)  # for the estimate of the tick's frame, bounded
            if timing is not None:  # lateness: against the planned start (after the wait)
                timing.due_s = due if plan is None or restarted else plan.due_s + waited
                timing.grid_s, timing.waited_s = grid, waited
            controller.tick()
            ticks += 1
            if on_tick is not None:
                on_tick()
            if not stop_sent and ((max_time_s is not None and t_next - t0 >= max_time_s)
                                  or (should_stop is not None and should_stop())):
                controller.command("stop", "loop")
                stop_sent = True
    except StreamEnd as e:  # a replay has used up its recording
        controller.input_ended(str(e))
        return LoopResult(ticks, t_next - t0, time.monotonic() - w0, overruns, controller.state)
    except BaseException as e:
        controller.abort(e)
        raise
    return LoopResult(ticks, clock.now_s() - t0, time.monotonic() - w0, overruns,
                      controller.state)
