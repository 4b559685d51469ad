"""Button presses from the operator's web page.

The HTTP server (``runtime.hmi.web``) runs in its own thread and calls :meth:`WebButtons.press`;
the controller's tick calls :meth:`poll`. Only configured button names are accepted, so a typo
in a request is an error the page shows, not a silent no-op.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable

from drivers.base import ButtonEvent, ButtonSource, DeviceNotConnectedError


class WebButtons(ButtonSource):
    name = "web_buttons"

    def __init__(self, buttons: Iterable[str], now_s: Callable[[], float]) -> None:
        self.buttons = frozenset(buttons)
        self._now_s = now_s
        self._lock = threading.Lock()
        self._queue: list[ButtonEvent] = []
        self._connected = False

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False
        with self._lock:
            self._queue.clear()

    @property
    def is_connected(self) -> bool:
        return self._connected

    def press(self, button: str) -> ButtonEvent:
        """Queue a press (thread-safe). Raises ValueError for a name that is not configured."""
        if button not in self.buttons:
            raise ValueError(f"unknown button {button!r}; configured: "
                             f"{', '.join(sorted(self.buttons))}")
        if not self._connected:
            raise DeviceNotConnectedError("web buttons: not connected")
        ev = ButtonEvent(self._now_s(), button, "web")
        with self._lock:
            self._queue.append(ev)
        return ev

    def poll(self) -> list[ButtonEvent]:
        with self._lock:
            out, self._queue = self._queue, []
        return out
