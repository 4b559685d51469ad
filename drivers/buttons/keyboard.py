"""Operator buttons on a keyboard: single key presses on a terminal, mapped to button names.

A reader thread reads characters from ``stream`` (stdin by default) and queues a press for each
mapped key; :meth:`KeyboardButtons.poll` never blocks. On a terminal the stream is put in
cbreak mode (keys arrive without Enter, no echo) and restored on ``disconnect``. On a pipe
(tests, scripts) characters are read as they come; newlines and unmapped keys are ignored.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable, Mapping
from typing import TextIO

from drivers.base import ButtonEvent, ButtonSource


class KeyboardButtons(ButtonSource):
    name = "keyboard_buttons"

    def __init__(self, keys: Mapping[str, str], now_s: Callable[[], float],
                 stream: TextIO | None = None) -> None:
        for k in keys:
            if len(k) != 1:
                raise ValueError(f"keyboard key must be a single character, got {k!r}")
        self.keys = dict(keys)
        self._now_s = now_s
        self._stream = stream
        self._lock = threading.Lock()
        self._queue: list[ButtonEvent] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._saved_tty = None
        self._connected = False

    def connect(self) -> None:
        if self._connected:
            return
        stream = self._stream if self._stream is not None else sys.stdin
        self._stream = stream
        self._stop.clear()
        try:
            fd = stream.fileno()
        except (AttributeError, OSError, ValueError):
            fd = None
        if fd is not None and os.isatty(fd):
            import termios
            import tty

            self._saved_tty = (fd, termios.tcgetattr(fd))
            tty.setcbreak(fd)
        self._thread = threading.Thread(target=self._read, name="keyboard-buttons", daemon=True)
        self._thread.start()
        self._connected = True

    def _read(self) -> None:
        stream = self._stream
        while not self._stop.is_set():
            try:
                ch = stream.read(1)
            except (OSError, ValueError):
                return
            if not ch:  # end of stream
                return
            name = self.keys.get(ch)
            if name is not None:
                ev = ButtonEvent(self._now_s(), name, "keyboard")
                with self._lock:
                    self._queue.append(ev)

    def disconnect(self) -> None:
        self._stop.set()
        if self._saved_tty is not None:
            import termios

            fd, attrs = self._saved_tty
            termios.tcsetattr(fd, termios.TCSADRAIN, attrs)
            self._saved_tty = None
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def poll(self) -> list[ButtonEvent]:
        with self._lock:
            out, self._queue = self._queue, []
        return out
