"""The live Foxglove server (`hrc-cell run --foxglove`): /cell/scene, /cell/state,
/cell/decision, /cell/model_check, /cell/cpu and /cell/trial (the field trial) over the
Foxglove WebSocket protocol
(``foxglove.websocket.v1``), served by the Foxglove SDK, with the same messages as the
session file (``drivers.streams.views``) built from the same status snapshot as the web page
(:class:`runtime.hmi.feed.StatusFeed`), polled 10 times a second on a thread of its own: it
never reaches into the controller, and costs the tick nothing.

Read-only: it advertises no capability (no client publishing, services or parameters), so
nothing can be commanded through it. Off the network by default (127.0.0.1); the Foxglove
protocol carries no token, so another address needs ``[hmi] foxglove_network = true``.
"""

from __future__ import annotations

import logging
import threading
import time

import foxglove

from drivers.streams.views import ViewChannels, view_specs
from runtime.controller.settings import is_loopback
from runtime.hmi.feed import StatusFeed
from runtime.hmi.web import HmiError

log = logging.getLogger("hrc_cell.foxglove")


class FoxgloveServer:
    def __init__(self, feed: StatusFeed, *, host: str = "127.0.0.1", port: int = 8766,
                 allow_network: bool = False, rate_hz: float = 10.0) -> None:
        if not is_loopback(host) and not allow_network:
            raise HmiError(f"the Foxglove server would be reachable from the network on "
                           f"{host!r} and its protocol carries no token: set [hmi] "
                           "foxglove_network = true to allow it")
        self.feed, self.host, self.rate_hz = feed, host, rate_hz
        self._port = port
        self.context = foxglove.Context()
        self.channels = {
            topic: foxglove.Channel(topic, schema=foxglove.Schema(
                name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data),
                message_encoding=spec.message_encoding, context=self.context)
            for topic, spec in view_specs().items()}
        self.views = ViewChannels(feed.layout, rate_hz, every=True)
        self.server = None
        self.sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self._port if self.server is None else self.server.port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def start(self) -> FoxgloveServer:
        self.server = foxglove.start_server(name="hrc-cell", host=self.host, port=self._port,
                                            context=self.context, capabilities=[])
        self._thread = threading.Thread(target=self._run, name="hmi-foxglove", daemon=True)
        self._thread.start()
        return self

    def publish(self, seq: int) -> int:
        """Publish the messages of the snapshot now and the events after ``seq``; returns the
        last event's number."""
        snap = self.feed.snapshot(history=False)
        events = self.feed.events_since(seq)
        if events:
            seq = events[-1]["seq"]
        now = time.time_ns()
        for topic, data, _t in self.views.messages((snap, events), lambda _t: now):
            self.channels[topic].log(data, log_time=now)
            self.sent += 1
        return seq

    def _run(self) -> None:
        seq, period = 0, 1.0 / self.rate_hz
        while not self._stop.wait(period):
            try:
                seq = self.publish(seq)
            except Exception:  # a view must never take the cell down
                log.exception("foxglove publish failed")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.server is not None:
            self.server.stop()

    def __enter__(self) -> FoxgloveServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
