"""Tick phase 3 of the cell controller (runtime/controller/core.py): the operator's buttons
and commands.

An operation button sets the current human operation ``h_op`` (hence g_h = mu[h_op]) and
feeds the model check's operations check; a command button, the web page or the keyboard
gives start, pause, resume/ack, reset, stop, finish and boxes_replaced. An acknowledgement
clears the pause reasons that need one (``ACK_REASONS``) when the robot is healthy, or asks a
driver with ``recover()`` to recover first, off the tick in real time. A mixin of
:class:`~runtime.controller.core.CellController`.
"""

from __future__ import annotations

from drivers.base import DeviceError
from runtime.controller.link import ACK_REASONS
from runtime.controller.machine import ACTIVE_STATES
from runtime.controller.settings import COMMAND_BUTTONS


class OperatorPhase:
    """The operator's buttons and commands (a controller mixin)."""

    def _take_buttons(self) -> None:
        try:
            events = self.buttons.poll()
        except DeviceError as e:
            self._warn("buttons", f"buttons failed: {e}")
            return
        for ev in events:
            op = self.button_ops.get(ev.button)
            if op is not None:
                if op != self.h_op:
                    self.h_op_since_s = self.now_s
                    if self.fit is not None:
                        self.fit.operation(self.now_s, op, self.x_h)
                self.h_op = op
                self._event("button", button=ev.button, op=op, source=ev.source,
                            press_t_s=round(ev.t_s, 3))
            elif ev.button in COMMAND_BUTTONS:
                self._event("button", button=ev.button, source=ev.source,
                            press_t_s=round(ev.t_s, 3))
                self._command(ev.button, ev.source)
            else:
                self._event("button_ignored", button=ev.button, source=ev.source)

    def _take_commands(self) -> None:
        streams = getattr(self.backend, "streams", None)  # recorded, or replayed
        taken = self._drain_commands() if streams is None else streams.commands(
            self._drain_commands)
        for name, source in taken:
            self._command(name, source)

    def _drain_commands(self) -> list[tuple[str, str]]:
        out = []
        while self._commands:
            out.append(self._commands.popleft())
        return out

    def _command(self, name: str, source: str) -> None:
        st = self.state
        cause = f"{name} ({source})"
        if name == "start":
            if st == "idle" and not self._send("start", cause):
                self._event("command_refused", command=name, reason=self._not_ready_reason())
        elif name == "pause":
            if st in ACTIVE_STATES or st == "paused":
                self.pause_reasons.add("operator")
            else:
                self._event("command_ignored", command=name, state=st)
        elif name in ("resume", "ack"):
            if st == "faulted":
                if self._send("reset", cause):
                    self.fault_reason = None
                else:
                    self._event("command_refused", command=name,
                                reason=self._not_ready_reason())
            elif self.pause_reasons & ACK_REASONS:
                self._acknowledge(name)
        elif name == "reset":
            if st == "faulted" and self._send("reset", cause):
                self.fault_reason = None
        elif name == "stop":
            self._send("stop", cause)
        elif name == "finish":
            self.finish_requested = True
            self._event("finish_requested", source=source)
            if st in ("idle", "faulted", "paused"):
                self._send("stop", cause)
        elif name == "boxes_replaced":
            if st == "waiting_for_boxes":
                self._boxes_replaced_pressed = True

    def _acknowledge(self, name: str) -> None:
        """The operator acknowledges the pause. With the robot healthy, the reasons that need an
        acknowledgement clear at once. Otherwise a driver with ``recover()`` (the UR driver:
        unlock the protective stop, restart the control script) is asked to recover, off the
        tick in real time, and the reasons clear when the robot reports healthy. A robot without
        it, or in an emergency stop, must be cleared at the robot first: the ack is refused."""
        rs = self.rs
        if self.link_ok and self.robot_healthy:
            self._clear_acked(f"operator {name}")
            return
        if rs is not None and rs.emergency_stop:
            self._event("command_refused", command=name,
                        reason="the emergency stop is still active: release it and power the "
                        "robot on, then acknowledge again")
            return
        recover = getattr(self.robot, "recover", None)
        if recover is None:
            what = ("the protective stop is still active: clear it on the teach pendant"
                    if rs is not None and rs.protective_stop
                    else "the robot program is not running: start it on the teach pendant")
            self._event("command_refused", command=name,
                        reason=f"{what}, then acknowledge again")
            return
        self._acked = True
        if self._job_alive("recovery"):
            self._event("command_refused", command=name, reason="a recovery is under way")
            return
        self._event("recovery_requested", command=name)
        self._start_job("recovery", lambda: self._do_recover(recover))

    def _do_recover(self, recover) -> None:
        try:
            recover(unlock_protective_stop=True)
            self._recovery_result = "ok"
        except Exception as e:
            self._recovery_result = f"failed: {type(e).__name__}: {e}"

    def _clear_acked(self, by: str) -> None:
        cleared = sorted(self.pause_reasons & ACK_REASONS)
        self.pause_reasons -= ACK_REASONS
        self._acked = False
        self._clear_cause = f"{by}: acknowledged {','.join(cleared)}"
        self._event("acknowledged", reasons=cleared, by=by)

    def _not_ready_reason(self) -> str:
        if not self.link_ok:
            return "no fresh robot connection"
        if not self.robot_healthy:
            return "the robot is not running normally (stop active or program not running)"
        if self.pause_reasons:
            return "unacknowledged: " + ", ".join(sorted(self.pause_reasons))
        return "not ready"
