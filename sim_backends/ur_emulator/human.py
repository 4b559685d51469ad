"""The simulated operator for the ``emulator`` backend: it walks in wall-clock time in the
runtime's process and is fed to the UR controller emulator, so the emulator's safety function
sees the same person the runtime tracks.

    human = EmulatedHuman(cfg, "127.0.0.2", seed=0)
    human.tracker.connect(); human.buttons.connect()   # starts walking and feeding
    est = human.tracker.read_latest()                  # HumanEstimate, t_s = time.monotonic()
    presses = human.buttons.poll()                     # the operator's operation buttons

The person is :class:`sim_backends.human.SimHuman` (the scenario's areas, goals, paths and
dwell times), stepped every ``step_s`` (20 ms) and sent to the emulator's control channel
(``set_human``). If feeding fails (the emulator is gone), the tracker reports STALE after
``stale_after_s``: the runtime then knows the emulator's world and its own disagree.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from drivers.base import (
    ButtonEvent,
    ButtonSource,
    DeviceError,
    HumanEstimate,
    HumanTracker,
    TrackStatus,
)
from sim_backends.human import SimHuman
from sim_backends.ur_emulator.process import EmulatorControl, EmulatorError


class EmulatedHuman:
    """A walking operator shared by the runtime (tracker, buttons) and the emulator."""

    def __init__(self, cfg, host: str, seed: int = 0, control_port: int = 30100,
                 step_s: float = 0.02, stale_after_s: float = 0.5) -> None:
        self.cfg = cfg
        self.host = host
        self.control = EmulatorControl(host, control_port, timeout_s=1.0)
        self.step_s = float(step_s)
        self.stale_after_s = float(stale_after_s)
        self.rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self._human = SimHuman(cfg.human, self.rng)
        self._lock = threading.Lock()
        self._pos = self._human.pos.copy()
        self._t0 = 0.0
        self._last_fed_t = -np.inf
        self._frame = 0
        self._queue: list[ButtonEvent] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._users = 0
        self.feed_errors = 0
        self.last_error = ""
        self.tracker = _Tracker(self)
        self.buttons = _Buttons(self)

    # the shared walking thread ----------------------------------------------------------
    def _acquire(self) -> None:
        with self._lock:
            self._users += 1
            if self._thread is not None:
                return
        try:
            self.control.call("set_human", position_m=[float(v) for v in self._pos])
        except EmulatorError as e:
            with self._lock:
                self._users -= 1
            raise DeviceError(f"UR emulator at {self.host}: control channel unreachable ({e}); "
                              f"start it with: hrc-cell emulator --host {self.host}") from None
        self._last_fed_t = time.monotonic()
        self._t0 = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="emulated-human", daemon=True)
        self._thread.start()

    def _release(self) -> None:
        with self._lock:
            self._users = max(0, self._users - 1)
            if self._users or self._thread is None:
                return
            th, self._thread = self._thread, None
        self._stop.set()
        th.join(2.0)
        self.control.close()

    def _run(self) -> None:
        h = self._human
        t_sim = 0.0
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self.step_s
            t_sim += self.step_s
            h.step(t_sim, self.step_s)
            now = time.monotonic()
            events = [ButtonEvent(now, ev.button, "sim") for ev in h.pop_events()]
            with self._lock:
                self._pos = h.pos.copy()
                self._frame += 1
                self._queue.extend(events)
            try:
                self.control.call("set_human", position_m=[float(v) for v in h.pos])
                self._last_fed_t = time.monotonic()
            except EmulatorError as e:
                self.feed_errors += 1
                self.last_error = str(e)
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

    def estimate(self) -> HumanEstimate:
        now = time.monotonic()
        with self._lock:
            pos, frame = self._pos.copy(), self._frame
        if now - self._last_fed_t > self.stale_after_s:
            return HumanEstimate(now, TrackStatus.STALE, None, 0.0, frame)
        if self._human.hidden:
            return HumanEstimate(now, TrackStatus.NO_PERSON, None, 0.0, frame)
        return HumanEstimate(now, TrackStatus.OK, pos, 1.0, frame)

    def pop_presses(self) -> list[ButtonEvent]:
        with self._lock:
            out, self._queue = self._queue, []
        return out


class _OwnerLease:
    """connect/disconnect for a device that is one user of the shared :class:`EmulatedHuman`:
    the first connect starts the walk, the last disconnect stops it."""

    def __init__(self, owner: EmulatedHuman) -> None:
        self.owner = owner
        self._connected = False

    def connect(self) -> None:
        if not self._connected:
            self.owner._acquire()
            self._connected = True

    def disconnect(self) -> None:
        if self._connected:
            self._connected = False
            self.owner._release()

    @property
    def is_connected(self) -> bool:
        return self._connected


class _Tracker(_OwnerLease, HumanTracker):
    name = "emulated_human_tracker"

    def read_latest(self) -> HumanEstimate:
        return self.owner.estimate()


class _Buttons(_OwnerLease, ButtonSource):
    name = "emulated_human_buttons"

    def poll(self) -> list[ButtonEvent]:
        return self.owner.pop_presses() if self._connected else []
