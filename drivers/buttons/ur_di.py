"""Operator buttons wired to the UR controller's digital inputs.

The buttons are read from the robot reading the cell controller already takes every tick
(``RobotState.digital_inputs``, the ``actual_digital_input_bits`` of RTDE), so there is no
second connection to the controller. Bit ``i`` is standard digital input ``DI i`` (0-7), then
configurable inputs (8-15) and tool inputs (16-17), as RTDE numbers them.

A press is the rising edge of a bit, debounced by :class:`drivers.base.Debouncer` (a rise
within ``min_interval_s`` of the previous accepted press of that input is a bounce). A button
already held when the source connects is not a press (its level seeds the debouncer). A reading
that is not connected, or older than the previous one, is ignored (a stale reading must not
look like a held button). Polling happens at the controller's tick rate, so a press must be
held at least one tick (100 ms at 10 Hz; a human press lasts 100-300 ms).
"""

from __future__ import annotations

from collections.abc import Mapping

from drivers.base import ButtonEvent, ButtonSource, Debouncer, FlagConnection, Robot

MAX_BIT = 63


class URDigitalInputButtons(FlagConnection, ButtonSource):
    name = "ur_di_buttons"

    def __init__(self, robot: Robot, bits: Mapping[int, str], min_interval_s: float = 0.3,
                 active_low: bool = False) -> None:
        for bit in bits:
            if not 0 <= int(bit) <= MAX_BIT:
                raise ValueError(f"digital input bit must be in 0..{MAX_BIT}, got {bit}")
        self.robot = robot
        self.bits = {int(b): n for b, n in bits.items()}
        self.active_low = active_low
        self.debouncer = Debouncer(min_interval_s)
        self._connected = False
        self._last_t: float | None = None

    def connect(self) -> None:
        self._connected = True
        self._last_t = None

    def poll(self) -> list[ButtonEvent]:
        if not self._connected:
            return []
        rs = self.robot.read_latest()
        if not rs.connected or (self._last_t is not None and rs.t_s <= self._last_t):
            return []
        first = self._last_t is None
        self._last_t = rs.t_s
        out = []
        for bit, name in self.bits.items():
            level = bool((rs.digital_inputs >> bit) & 1) != self.active_low
            key = f"DI{bit}"
            if first:
                self.debouncer._last_level[key] = level
            elif self.debouncer.update(key, level, rs.t_s):
                out.append(ButtonEvent(rs.t_s, name, "ur_di"))
        return out
