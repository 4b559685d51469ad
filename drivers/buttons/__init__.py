"""Operator button sources: the operator presses a button when starting each own operation
(goal segmentation), and uses start/pause/resume/stop/ack buttons.

Every source implements :class:`drivers.base.ButtonSource` and yields edge-triggered,
debounced :class:`drivers.base.ButtonEvent` objects named by configured button names
(``"op:packing"``, ``"pause"``...). What a name means is decided by the runtime, not here.

- :mod:`drivers.buttons.ur_di`: UR digital inputs, read from the robot reading's
  ``digital_inputs`` bits (no second connection to the controller).
- :mod:`drivers.buttons.keyboard`: single keys on a terminal (or any text stream).
- :mod:`drivers.buttons.web`: presses handed in by the web page's HTTP server.
- :mod:`drivers.buttons.combined`: merges several sources, oldest first, and drops bounces
  (the same button again within ``min_interval_s``), whatever source they came from.
"""

from drivers.buttons.combined import CombinedButtons, EventDebouncer
from drivers.buttons.keyboard import KeyboardButtons
from drivers.buttons.ur_di import URDigitalInputButtons
from drivers.buttons.web import WebButtons

__all__ = ["CombinedButtons", "EventDebouncer", "KeyboardButtons", "URDigitalInputButtons",
           "WebButtons"]
