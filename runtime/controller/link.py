"""Tick phase 1 of the cell controller (runtime/controller/core.py): the robot's readings, the
link and the safety state.

A lost link (no reading, a disconnected driver, readings older than ``robot_stale_s``) pauses
the cell and reconnects (unless the driver reconnects by itself: the UR driver's watchdog);
the cell resumes only after ``fresh_s`` of fresh, advancing readings. A protective or
emergency stop, or the robot program not running, pauses until the robot reports the stop
cleared *and* the operator acknowledges (runtime/controller/operator.py). A mixin of
:class:`~runtime.controller.core.CellController`: the state it reads and writes is the
controller's (``rs``, ``pause_reasons``, ``link_ok``, ``robot_healthy``, ...).
"""

from __future__ import annotations

from drivers.base import DeviceError, RobotState

UR_ROBOT_MODE_RUNNING = 7
#: pause reasons that need the operator's acknowledgement (the others clear by themselves)
ACK_REASONS = frozenset({"operator", "protective_stop", "emergency_stop", "robot_not_running"})


class LinkPhase:
    """Reading the robot, watching its link and its safety state (a controller mixin)."""

    def _read_robot(self) -> RobotState | None:
        try:
            rs = self.robot.read_latest()
        except DeviceError as e:
            self._warn("robot_read", f"robot reading failed: {e}")
            return None
        self.rs = rs
        if self._poll_robot_events is not None:
            for ev in self._poll_robot_events():
                self._event("robot_event", event=ev.kind, message=ev.message)
        return rs

    def _watch_link(self, rs: RobotState | None, now: float) -> None:
        st = self.settings
        ok = rs is not None and rs.connected and now - rs.t_s <= st.robot_stale_s
        advancing = ok and (self._prev_robot_t is None or rs.t_s > self._prev_robot_t)
        if rs is not None:
            self._prev_robot_t = rs.t_s
        result = self._job_result("reconnect", "_reconnect_result")
        if result is not None:
            self._event("reconnect_attempt", result=result)
        if not ok:
            if "connection_lost" not in self.pause_reasons:
                self.pause_reasons.add("connection_lost")
                age = None if rs is None else round(now - rs.t_s, 3)
                self._event("connection_lost", connected=None if rs is None else rs.connected,
                            reading_age_s=age)
                self._warn("connection", "robot connection lost: reconnecting")
            self._fresh_since = None
            self._reconnect(now)
        elif "connection_lost" in self.pause_reasons:
            if not advancing:
                self._fresh_since = None
            elif self._fresh_since is None:
                self._fresh_since = now
            if self._fresh_since is not None and now - self._fresh_since + 1e-9 >= st.fresh_s:
                self.pause_reasons.discard("connection_lost")
                self._clear_cause = "connection restored"
                self._event("connection_restored", fresh_s=st.fresh_s)
                self._warn("connection", None)
        self.link_ok = ok and "connection_lost" not in self.pause_reasons

    def _reconnect(self, now: float) -> None:
        if getattr(getattr(self.robot, "cfg", None), "reconnect", False):
            return  # the driver reconnects by itself (the UR driver's watchdog)
        if now - self._reconnect_at < self.settings.reconnect_interval_s:
            return
        self._reconnect_at = now
        if self._job_alive("reconnect"):
            self._warn("connection", "robot connection lost: a reconnect attempt is still "
                       "running")
            return
        self._start_job("reconnect", self._do_reconnect)

    def _do_reconnect(self) -> None:
        fn = getattr(self.robot, "reconnect", None) or self.robot.connect
        try:
            fn()
            self._reconnect_result = "connected"
        except Exception as e:
            self._reconnect_result = f"failed: {type(e).__name__}: {e}"

    def _watch_safety(self, rs: RobotState) -> None:
        checks = (("emergency_stop", rs.emergency_stop), ("protective_stop", rs.protective_stop))
        for reason, active in checks:
            if active and reason not in self.pause_reasons:
                self.pause_reasons.add(reason)
                self._acked = False
                self._event(reason, safety_mode=rs.safety_mode, robot_mode=rs.robot_mode)
        running = rs.program_running and rs.robot_mode == UR_ROBOT_MODE_RUNNING
        stopped = rs.emergency_stop or rs.protective_stop
        if not running and not stopped and "robot_not_running" not in self.pause_reasons:
            self.pause_reasons.add("robot_not_running")  # (an ack given stays valid)
            self._event("robot_not_running", program_running=rs.program_running,
                        robot_mode=rs.robot_mode)
        self.robot_healthy = running and not stopped
        result = self._job_result("recovery", "_recovery_result")
        if result is not None:
            self._event("recovery", result=result)
            if result != "ok":
                self._acked = False
                self._event("command_refused", command="ack", reason=f"recovery {result}")
        if self._acked and self.robot_healthy and self.pause_reasons & ACK_REASONS:
            self._clear_acked("operator (after recovery)")
