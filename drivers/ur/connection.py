"""URRobot's connection and watchdog (a mixin of :class:`drivers.ur.driver.URRobot`):
connect and its checks, the interface processes (receiver, control, IO) and the command
worker thread, disconnect, and the watchdog that detects a lost connection and reconnects;
the transitions of the readings (stops, program, robot mode) as events. See the driver's
module docstring for the faults this is shaped by."""

from __future__ import annotations

import collections
import concurrent.futures
import logging
import math
import threading
import time
import weakref
from collections.abc import Callable

import numpy as np

from drivers.base import RobotState
from drivers.ur import wire
from drivers.ur.client import (
    _import_ur_rtde,
    _map_rtde_error,
    end_interface,
    open_control_interface,
    open_io_interface,
)
from drivers.ur.errors import (
    URConfigError,
    URConnectionError,
    UREmergencyStopError,
    URError,
    URNotInRemoteControlError,
    URProgramNotRunningError,
    URProtectiveStopError,
    URRobotNotReadyError,
)
from drivers.ur.parts import HoldsAsyncStatus, _async_update
from drivers.ur.readings import RECIPE, ROBOT_MODE_RUNNING, ROBOT_MODES, ConnectionState, _Reader
from drivers.ur.remote import RemoteReceiver

log = logging.getLogger("hrc.ur")


class _Worker(threading.Thread):
    """The only thread that calls rtde_control / rtde_io: runs queued commands, and when idle
    refreshes the asynchronous-operation status and the connection flag."""

    def __init__(self, robot: HoldsAsyncStatus, c, io) -> None:
        super().__init__(name="ur-worker", daemon=True)
        self.robot_ref = weakref.ref(robot)
        self.c, self.io = c, io
        self.queue: collections.deque = collections.deque()
        self.cond = threading.Condition()
        self.stop_flag = threading.Event()
        self.busy_since: float | None = None
        self.busy_what = ""
        self.c_connected = True
        self.c_disconnected_since: float | None = None

    def submit(self, what: str, fn: Callable, front: bool = False) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()
        with self.cond:
            item = (what, fn, fut)
            if front:
                self.queue.appendleft(item)
            else:
                self.queue.append(item)
            self.cond.notify()
        return fut

    def run(self) -> None:
        while not self.stop_flag.is_set():
            with self.cond:
                if not self.queue:
                    self.cond.wait(0.01)  # a command wakes it at once
                item = self.queue.popleft() if self.queue else None
            robot = self.robot_ref()
            if robot is None:
                return
            if item is not None:
                what, fn, fut = item
                if not fut.set_running_or_notify_cancel():
                    continue
                self.busy_since, self.busy_what = time.monotonic(), what
                try:
                    fut.set_result(fn(self.c, self.io))
                except BaseException as e:  # noqa: BLE001 - handed to the caller
                    fut.set_exception(e)
                finally:
                    self.busy_since = None
            if self.c is not None and not self.stop_flag.is_set():
                try:
                    st, conn = self.c.status()  # one round trip to its process
                    robot._async = _async_update(robot._async, int(st.operationId()),
                                                 bool(st.isAsyncOperationRunning()))
                except Exception:  # noqa: BLE001
                    conn = False
                now = time.monotonic()
                if conn:
                    self.c_disconnected_since = None
                elif self.c_disconnected_since is None:
                    self.c_disconnected_since = now
                self.c_connected = conn
            del robot

    def cancel_pending(self) -> None:
        with self.cond:
            while self.queue:
                _, _, fut = self.queue.popleft()
                fut.cancel()


class _Connection:
    """Connection, watchdog and reconnection of :class:`drivers.ur.driver.URRobot` (mixin)."""

    # ------------------------------------------------------------------ connect
    def connect(self) -> None:
        """Connect and check the controller. Raises URConnectionError (unreachable, silent),
        URNotInRemoteControlError, URProtectiveStopError, UREmergencyStopError,
        URRobotNotReadyError, URProgramNotRunningError, URUnknownVariableError or
        URConfigError (TCP offset disagrees with the controller)."""
        if self._state is not ConnectionState.DISCONNECTED:
            return
        try:
            self._connect()
        except BaseException:
            self._teardown()
            raise
        self._state = ConnectionState.CONNECTED
        self._reset_transitions()
        self._wd_stop.clear()
        self._watchdog = threading.Thread(target=self._watch_loop, name="ur-watchdog",
                                          daemon=True)
        self._watchdog.start()
        self._emit("connected", f"{self.frequency_hz:g} Hz, PolyScope "
                                f"{'.'.join(map(str, self.controller_version or ()))}"
                                + ("" if self._control_ready else
                                   f"; no control: {self._control_reason}"))

    def _connect(self) -> None:
        cfg, host = self.cfg, self.host
        _import_ur_rtde()
        probe = wire.probe_rtde(host, cfg.connect_timeout_s)
        if probe.result is wire.ProbeResult.UNREACHABLE:
            raise URConnectionError(host, f"cannot reach the controller: {probe.detail} (is it "
                                          "powered on, and is the address right?)")
        if not probe.ok:
            raise URConnectionError(host, f"the controller does not stream RTDE data: "
                                          f"{probe.detail}")
        self.controller_version = probe.version
        try:
            report = wire.read_controller_report(host, cfg.connect_timeout_s)
        except wire.DashboardError as e:
            raise URConnectionError(host, f"dashboard server unreachable: {e}") from None
        self.controller_version = report.polyscope_version or probe.version
        if not cfg.read_only:
            self._check_report(report)
        r = self._new_receiver()
        self._r = r
        major = (probe.version or (5,))[0]
        self.frequency_hz = cfg.frequency_hz or (500.0 if major > 3 else 125.0)
        self._first_reading.clear()
        self._start_reader(r)
        if not self._first_reading.wait(cfg.connect_timeout_s):
            raise URConnectionError(host, f"no RTDE data within {cfg.connect_timeout_s:g} s "
                                          "of connecting")
        self._check_tcp_offset()
        self._reset_transitions()
        if not cfg.read_only:
            err = self._open_control()
            if err is not None:
                raise err
        elif cfg.enable_speed_slider:
            self._open_io_only()

    def _check_report(self, report: wire.ControllerReport) -> None:
        host = self.host
        if report.remote_control is False:
            raise URNotInRemoteControlError(
                host, "the teach pendant is in local control: switch it to Remote Control "
                      "(PolyScope header, or Settings > System > Remote Control)")
        if "EMERGENCY" in report.safety_status:
            raise UREmergencyStopError(
                host, f"emergency stop ({report.safety_status}): release the emergency stop "
                      "button, then power on and release the brakes on the teach pendant")
        if report.safety_status == "PROTECTIVE_STOP":
            raise URProtectiveStopError(
                host, "protective stop: find and remove its cause, then unlock it on the teach "
                      "pendant (or URRobot.recover(unlock_protective_stop=True) once connected "
                      "read-only)")
        if report.safety_status not in ("NORMAL", "REDUCED"):
            raise URProtectiveStopError(host, f"safety status {report.safety_status}: clear it "
                                              "on the teach pendant")
        if report.robot_mode != "RUNNING":
            raise URRobotNotReadyError(
                host, f"robot mode {report.robot_mode}: power the arm on and release the "
                      "brakes on the teach pendant")

    def _check_tcp_offset(self) -> None:
        if self.cfg.tcp_offset is None:
            return
        err = self._tcp_error_m
        if not math.isfinite(err) or err > self.cfg.tcp_check_tolerance_m:
            st = self._latest
            raise URConfigError(
                self.cfg.source, "tcp_offset",
                f"{list(self.cfg.tcp_offset)} puts the TCP {err * 1e3:.1f} mm away from the "
                f"controller's TCP pose {np.round(st.tcp_pose[:3], 4).tolist() if st else '?'} "
                f"(tolerance {self.cfg.tcp_check_tolerance_m * 1e3:.1f} mm): set it to the TCP "
                "configured on the teach pendant (Installation > General > TCP)")

    def _new_receiver(self) -> RemoteReceiver:
        """A receive interface in its own process (drivers/ur/remote.py), at ``reader_nice``."""
        cfg = self.cfg
        try:
            r = RemoteReceiver(self.host, cfg.frequency_hz or -1.0, list(RECIPE),
                               poll_s=cfg.poll_interval_s, nice=cfg.reader_nice,
                               timeout_s=self._construct_timeout_s)
        except RuntimeError as e:
            raise _map_rtde_error(self.host, e, "RTDE receive interface") from None
        if r.info.get("nice_error"):
            self._emit("warning", f"reader_nice {cfg.reader_nice} refused "
                                  f"({r.info['nice_error']}): reading at the process's "
                                  "priority (needs CAP_SYS_NICE below 0)")
        return r

    def _start_reader(self, r: RemoteReceiver) -> None:
        self._reader = _Reader(self, r)
        self._reader.start()

    def _stop_reader(self) -> None:
        """Stop the reader thread and end the receiver's process."""
        rd, self._reader = self._reader, None
        r, self._r = self._r, None
        if rd is not None:
            rd.stop_flag.set()
        if r is not None:
            end_interface(r)
            self.stats["receiver_processes_ended"] += 1
        if rd is not None:
            rd.join(0.5)
            if rd.is_alive():  # descheduled on a loaded machine; it ends on its own
                self.stats["abandoned_calls"] += 1

    def _open_control(self) -> URError | None:
        """Create the control (and IO) interfaces; returns the error instead of raising."""
        _, rtde_control, _ = _import_ur_rtde()
        cfg, host = self.cfg, self.host
        st = self._latest
        reason = self._control_blocker(st, for_start=True)
        if reason is not None:
            self._control_ready, self._control_reason = False, reason[1]
            return reason[0]
        freq = cfg.frequency_hz or -1.0
        try:
            # on the register range that worked last, or the other one when it is held by
            # someone else (a fieldbus adapter, a URCap; drivers/ur/client.py)
            c, upper = open_control_interface(rtde_control, host, freq,
                                              upper=self._upper_registers,
                                              timeout_s=self._construct_timeout_s)
        except RuntimeError as e:
            err = _map_rtde_error(host, e, "RTDE control interface")
            self._control_ready, self._control_reason = False, str(err)
            return err
        io = None
        if cfg.enable_speed_slider:
            try:
                io = open_io_interface(host, upper, self._construct_timeout_s)
            except RuntimeError as e:
                end_interface(c)
                err = _map_rtde_error(host, e, "RTDE IO interface")
                self._control_ready, self._control_reason = False, str(err)
                return err
        if upper != self._upper_registers:
            self.stats["register_range_switches"] += 1
            self._emit("registers_switched", f"RTDE input registers {'24-47' if upper else '0-23'}"
                       f": the others are held by another client")
            self._upper_registers = upper
        self._c, self._io = c, io
        self._worker = _Worker(self, c, io)
        self._worker.start()
        if not self._wait(lambda s: s.program_running, cfg.program_start_timeout_s):
            self._control_ready = False
            self._control_reason = "control script not running"
            return URProgramNotRunningError(
                host, f"the control script did not start within {cfg.program_start_timeout_s:g}"
                      " s of uploading it")
        if io is not None and cfg.speed_slider_fraction is not None:
            fut = self._worker.submit("setSpeedSlider",
                                      lambda c, io: io.setSpeedSlider(cfg.speed_slider_fraction))
            fut.result(cfg.command_timeout_s)
        self._control_ready, self._control_reason = True, ""
        return None

    def _open_io_only(self) -> None:
        _import_ur_rtde()
        try:
            io = open_io_interface(self.host, self._upper_registers, self._construct_timeout_s)
        except RuntimeError as e:
            raise _map_rtde_error(self.host, e, "RTDE IO interface") from None
        self._io = io
        self._worker = _Worker(self, None, io)
        self._worker.start()

    def _control_blocker(self, st: RobotState | None, for_start: bool = False
                         ) -> tuple[URError, str] | None:
        """Why motions cannot run now (an error and a short reason), or None."""
        host = self.host
        if st is None:
            return URConnectionError(host, "no reading yet"), "no reading"
        if st.emergency_stop:
            return (UREmergencyStopError(host, "emergency stop active: release it, then power "
                                               "on and release the brakes on the pendant"),
                    "emergency stop")
        if st.protective_stop:
            return (URProtectiveStopError(host, "protective stop: remove its cause and unlock it "
                                                "(pendant or recover(unlock_protective_stop="
                                                "True))"), "protective stop")
        if st.robot_mode != ROBOT_MODE_RUNNING:
            name = ROBOT_MODES.get(st.robot_mode, str(st.robot_mode))
            return (URRobotNotReadyError(host, f"robot mode {name}: power on and release the "
                                               "brakes on the teach pendant"),
                    f"robot mode {name}")
        if not for_start and not st.program_running:
            return (URProgramNotRunningError(host, "the control script is not running (stopped "
                                                   "on the pendant or by a fault): call "
                                                   "recover()"), "program not running")
        return None

    def _wait(self, pred: Callable[[RobotState], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self._latest
            if st is not None and self._last_new_t is not None and \
                    self._last_new_t > time.monotonic() - self.cfg.stale_after_s and pred(st):
                return True
            time.sleep(0.005)
        return False

    # ------------------------------------------------------------------ disconnect
    def disconnect(self) -> None:
        """Stop the threads and close every interface (bounded; never hangs)."""
        was = self._state
        self._wd_stop.set()
        wd = self._watchdog
        if wd is not None and wd is not threading.current_thread():
            cfg = self.cfg  # an attempt's bounded steps: the probe, two interfaces, two waits
            wd.join(2 * cfg.reconnect_timeout_s + cfg.probe_timeout_s + cfg.connect_timeout_s
                    + cfg.program_start_timeout_s + 2.0)
        self._watchdog = None
        self._teardown()
        self._state = ConnectionState.DISCONNECTED
        if was is not ConnectionState.DISCONNECTED:
            self._emit("closed", "disconnected by the caller")

    def _teardown(self) -> None:
        self._fail_motion("driver disconnected")
        self._stop_reader()
        self._dispose_control()
        self._control_ready, self._control_reason = False, "not connected"

    def _dispose_control(self) -> None:
        """End the control and IO interfaces: each lives in its own process
        (drivers/ur/remote.py), ended with every thread of ur_rtde's in it, also while the
        worker is inside one of its calls (that call then fails) and while ur_rtde is inside
        its own reconnect (which, in the driver's process, raced into a segfault)."""
        w, self._worker = self._worker, None
        if w is not None:
            w.stop_flag.set()
            w.cancel_pending()
            with w.cond:
                w.cond.notify()
        for o in (self._c, self._io):
            if o is not None:
                end_interface(o)
                self.stats["control_processes_ended"] += 1
        self._c = self._io = None
        if w is not None:
            w.join(0.5)
            if w.is_alive():
                self.stats["abandoned_calls"] += 1
        self._async = None
        self._control_ready = False

    # ------------------------------------------------------------------ the watchdog
    def _watch_loop(self) -> None:
        while not self._wd_stop.wait(0.01):
            try:
                self._watch_once()
            except Exception:  # noqa: BLE001 - the watchdog must survive anything
                log.exception("UR watchdog")
        if self._state is ConnectionState.DISCONNECTED:
            self._teardown()  # disconnect() stopped waiting for it: end what it built since

    def _watch_once(self) -> None:
        cfg = self.cfg
        now = time.monotonic()
        st = self._latest
        age = now - self._last_new_t if self._last_new_t is not None else math.inf
        if self._state in (ConnectionState.CONNECTED, ConnectionState.STALE):
            reason = None
            rd, w = self._reader, self._worker
            if rd is not None and not rd.r.alive:
                reason = f"the RTDE receiver process ended ({rd.r.exit_text()})"
            elif rd is None or not rd.connected:
                reason = "the controller closed the RTDE connection"
            elif age > cfg.lost_after_s:
                reason = f"no RTDE data for {age:.1f} s"
            elif w is not None and w.busy_since is not None and \
                    now - w.busy_since > cfg.command_timeout_s:
                reason = (f"the controller did not acknowledge {w.busy_what} within "
                          f"{cfg.command_timeout_s:g} s")
            elif w is not None and w.c is not None and w.c_disconnected_since is not None and \
                    now - w.c_disconnected_since > 0.1:
                reason = "the control interface lost its connection"
                alive = getattr(w.c, "alive", True)
                if not alive:
                    reason = f"the control interface's process ended ({w.c.exit_text()})"
            if reason is not None:
                self._set_lost(reason)
            elif age > cfg.stale_after_s and self._state is ConnectionState.CONNECTED:
                self._state = ConnectionState.STALE
                self._emit("stale", f"newest reading is {age * 1e3:.0f} ms old")
            elif age <= cfg.stale_after_s and self._state is ConnectionState.STALE:
                self._state = ConnectionState.CONNECTED
                self._emit("fresh", "")
        if st is not None and age <= cfg.stale_after_s:
            self._transitions(st)
        if self._state is ConnectionState.LOST and cfg.reconnect and now >= self._next_attempt_t:
            self._attempt_reconnect()
            self._next_attempt_t = time.monotonic() + cfg.reconnect_interval_s

    def _set_lost(self, reason: str) -> None:
        self._state = ConnectionState.LOST
        self._control_ready, self._control_reason = False, f"connection lost: {reason}"
        self._fail_motion(f"connection lost: {reason}")
        self._dispose_control()  # ends ur_rtde's own reconnect with the interface's process
        self._attempts = 0
        self._next_attempt_t = time.monotonic()
        self._emit("disconnected", reason)

    def _attempt_reconnect(self) -> None:
        cfg, host = self.cfg, self.host
        self._attempts += 1
        self._emit("reconnecting", f"attempt {self._attempts}")
        probe = wire.probe_rtde(host, cfg.probe_timeout_s)
        if not probe.ok:
            self._reconnect_failed(probe.detail)
            return
        self._dispose_control()
        t_attempt = time.monotonic()
        try:
            self._restore_receive()
        except URError as e:
            self._reconnect_failed(str(e))
            return
        if not self._wait(lambda s: s.t_s >= t_attempt, cfg.connect_timeout_s):
            self._reconnect_failed("reconnected, but no RTDE data arrived within "
                                   f"{cfg.connect_timeout_s:g} s")
            return
        self._reset_transitions()
        msg = ""
        if not cfg.read_only:
            err = self._open_control()
            if isinstance(err, URConnectionError):
                # transient (e.g. IN_USE: the old interface's connection is not gone yet)
                self._dispose_control()
                self._reconnect_failed(f"control interface: {err}")
                return
            if err is not None:
                # the robot's state blocks motion (a stop, powered off...): the operator acts,
                # then recover() builds the control interface
                msg = f"; no control: {err}"
                self._emit("control_unavailable", str(err))
        self._state = ConnectionState.CONNECTED
        self.stats["reconnects"] += 1
        self._emit("reconnected", f"after {self._attempts} attempt(s){msg}")

    def _reconnect_failed(self, detail: str) -> None:
        self.stats["reconnect_failures"] += 1
        self._emit("reconnect_failed", detail)

    def _restore_receive(self) -> None:
        """A new receiver process, unless the stream came back by itself. Never reconnects an
        interface: ur_rtde's reconnect() can block forever against a controller that
        handshakes and sends nothing; a constructor that does not return is bounded."""
        r, rd = self._r, self._reader
        fresh = self._last_new_t is not None and \
            time.monotonic() - self._last_new_t <= self.cfg.stale_after_s
        if r is not None and rd is not None and rd.connected and fresh:
            return  # the stream came back by itself
        self._stop_reader()
        r = self._new_receiver()
        if not r.info.get("connected", True):
            end_interface(r)  # the constructor gave up waiting for data (after ~2.5 s)
            self.stats["receiver_processes_ended"] += 1
            raise URConnectionError(self.host, "a new RTDE receive interface connected but got "
                                               "no data")
        self._r = r
        self._start_reader(r)

    @staticmethod
    def _observed(st: RobotState) -> dict:
        return {"protective_stop": st.protective_stop, "emergency_stop": st.emergency_stop,
                "program_running": st.program_running, "robot_mode": st.robot_mode}

    def _reset_transitions(self) -> None:
        """Changes are reported relative to the newest reading from now on."""
        st = self._latest
        self._prev = self._observed(st) if st is not None else {}

    def _transitions(self, st: RobotState) -> None:
        prev = self._prev
        cur = self._observed(st)
        if not prev:
            self._prev = cur
            return
        if cur["protective_stop"] != prev["protective_stop"]:
            self._emit("protective_stop" if cur["protective_stop"] else
                       "protective_stop_cleared")
        if cur["emergency_stop"] != prev["emergency_stop"]:
            self._emit("emergency_stop" if cur["emergency_stop"] else "emergency_stop_cleared")
        if cur["program_running"] != prev["program_running"]:
            self._emit("program_running" if cur["program_running"] else "program_stopped",
                       f"runtime state {st.runtime_state}")
        if cur["robot_mode"] != prev["robot_mode"]:
            self._emit("robot_mode", ROBOT_MODES.get(st.robot_mode, str(st.robot_mode)))
        if self.cfg.tcp_offset is not None:
            bad = self._tcp_error_m > self.cfg.tcp_check_tolerance_m
            if bad and not self._tcp_mismatch_reported:
                self._emit("tcp_mismatch", f"FK with tcp_offset is {self._tcp_error_m * 1e3:.1f}"
                                           " mm from the controller's TCP (TCP changed on the "
                                           "pendant?)")
            self._tcp_mismatch_reported = bad
        self._prev = cur
