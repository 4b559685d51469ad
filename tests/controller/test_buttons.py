"""Operator buttons: every source, debouncing, and a press changing the human goal g_h."""

from __future__ import annotations

import io
import os
import threading
import time

import numpy as np
import pytest

from drivers.base import ButtonEvent, ButtonSource, Robot, RobotState
from drivers.buttons import (
    CombinedButtons,
    EventDebouncer,
    KeyboardButtons,
    URDigitalInputButtons,
    WebButtons,
)
from runtime.config import ConfigError
from runtime.controller.settings import default_keys, parse_station
from runtime.dataset import load_dataset


class _Queue(ButtonSource):
    """A button source fed by the test (unit tests of the combiner only)."""

    def __init__(self):
        self.q, self._c = [], False

    def connect(self):
        self._c = True

    def disconnect(self):
        self._c = False

    @property
    def is_connected(self):
        return self._c

    def poll(self):
        out, self.q = self.q, []
        return out


def test_event_debouncer_drops_repeats_of_one_button_only():
    d = EventDebouncer(0.3)
    ev = [ButtonEvent(t, b) for t, b in [(0.0, "a"), (0.004, "a"), (0.01, "b"), (0.2, "a"),
                                         (0.31, "a"), (0.32, "b")]]
    assert [d.accept(e) for e in ev] == [True, False, True, False, True, True]
    assert d.rejected == 2


def test_combined_buttons_merge_sources_oldest_first_and_debounce_across_them():
    a, b = _Queue(), _Queue()
    c = CombinedButtons([a, b], 0.3)
    c.connect()
    assert a.is_connected and b.is_connected
    a.q = [ButtonEvent(1.0, "op:x", "a"), ButtonEvent(2.0, "pause", "a")]
    b.q = [ButtonEvent(1.1, "op:x", "b"), ButtonEvent(1.5, "op:y", "b")]
    got = c.poll()
    assert [(e.t_s, e.button) for e in got] == [(1.0, "op:x"), (1.5, "op:y"), (2.0, "pause")]


class _DIRobot(Robot):
    """Readings with chosen digital input bits (unit test of the DI source only)."""

    name = "di_robot"

    def __init__(self):
        self.t, self.bits, self.connected = 0.0, 0, True

    def connect(self):
        pass

    def disconnect(self):
        pass

    @property
    def is_connected(self):
        return True

    def read_latest(self):
        z = np.zeros(3)
        return RobotState(self.t, np.zeros(6), np.zeros(6), z, 1.0, digital_inputs=self.bits,
                          connected=self.connected)

    def move_l(self, *a):
        raise NotImplementedError

    def move_j(self, *a):
        raise NotImplementedError

    def motion_status(self):
        raise NotImplementedError

    def stop(self):
        pass


def test_ur_digital_inputs_are_edge_triggered_and_debounced():
    r = _DIRobot()
    di = URDigitalInputButtons(r, {0: "op:a", 3: "pause"}, min_interval_s=0.3)
    r.bits = 0b1  # held when we connect: not a press
    di.connect()
    assert di.poll() == []
    seq = []
    for t, bits in [(0.1, 0b0), (0.2, 0b1), (0.3, 0b1), (0.31, 0b0), (0.32, 0b1),  # bounce
                    (0.4, 0b1000), (0.5, 0b0), (0.7, 0b1)]:
        r.t, r.bits = t, bits
        seq += [(e.t_s, e.button, e.source) for e in di.poll()]
    assert seq == [(0.2, "op:a", "ur_di"), (0.4, "pause", "ur_di"), (0.7, "op:a", "ur_di")]
    # a reading that is not newer, or from a lost connection, is no press
    r.bits = 0
    r.t = 0.8
    di.poll()
    r.bits, r.t = 1, 0.8
    assert di.poll() == []
    r.t, r.connected = 2.0, False
    assert di.poll() == []


def test_keyboard_keys_become_presses():
    rfd, wfd = os.pipe()
    stream = os.fdopen(rfd, "r")
    t = {"now": 5.0}
    kb = KeyboardButtons({"1": "op:packing", "p": "pause"}, lambda: t["now"], stream)
    kb.connect()
    os.write(wfd, b"1x\np")
    deadline = time.monotonic() + 30  # the reader thread's turn may be late on a busy machine
    got = []
    while len(got) < 2 and time.monotonic() < deadline:
        got += kb.poll()
        time.sleep(0.01)
    assert [(e.button, e.source, e.t_s) for e in got] == [("op:packing", "keyboard", 5.0),
                                                          ("pause", "keyboard", 5.0)]
    os.close(wfd)
    kb.disconnect()
    with pytest.raises(ValueError):
        KeyboardButtons({"ab": "pause"}, lambda: 0.0, io.StringIO())


def test_web_buttons_accept_only_configured_names():
    w = WebButtons(["op:a", "start"], lambda: 1.5)
    w.connect()
    ev = w.press("op:a")
    assert (ev.t_s, ev.button, ev.source) == (1.5, "op:a", "web")
    with pytest.raises(ValueError, match="unknown button"):
        w.press("op:zz")
    presses = []

    def hammer():
        for _ in range(200):
            presses.append(w.press("start"))

    threads = [threading.Thread(target=hammer) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(w.poll()) == 801  # thread-safe: nothing lost


def test_an_operation_button_changes_the_human_goal(make_session, h, cfg):
    s = make_session(max_tasks=3, autostart=True, web=True)
    ctl = s.controller
    h.run_until(ctl, lambda: ctl.state == "picking")
    j = cfg.human.areas.index(next(a for a in cfg.human.areas if a.name == "inspection"))
    other = (j + 1) % len(cfg.human.areas)
    s.backend.web_buttons.press(cfg.human.areas[other].button)
    h.step(ctl)
    assert ctl.h_op == other
    s.backend.web_buttons.press(cfg.human.areas[j].button)
    h.step(ctl)
    assert ctl.h_op == j
    snap = ctl.snapshot()
    assert snap["h_op_name"] == "inspection"
    assert snap["g_h_m"] == pytest.approx(list(ctl.goal_table.mu[j]), abs=1e-4)
    h.step(ctl, 3)
    ctl.recorder.drain()  # the rows given so far written by its thread
    ds = load_dataset(ctl.recorder.dir)
    assert ds.h_op[-1] == j  # recorded with the sample
    assert ctl.context().h_op == j  # and what the scheduler sees
    ev = [e for e in h.events(ctl, "button") if e["source"] == "web"]
    assert [e["op"] for e in ev] == [other, j]


def test_a_bouncing_button_counts_once(make_session, h, cfg):
    s = make_session(max_tasks=20, autostart=True)
    ctl, cell = s.controller, s.backend.sim
    cell.inject_button_bounce(extra=3, spacing_s=0.005)
    n0 = len(h.events(ctl, "button"))
    h.run_until(ctl, lambda: len(h.events(ctl, "button")) > n0, max_s=120, what="a press")
    h.step(ctl, 5)
    presses = h.events(ctl, "button")[n0:]
    assert len(presses) == 1
    assert s.backend.buttons.debouncer.rejected == 3
    assert ctl.h_op == cell.human.op


def test_keyboard_drives_the_controller(make_session, h):
    rfd, wfd = os.pipe()
    s = make_session(max_tasks=20, autostart=True, keyboard=True,
                     keyboard_stream=os.fdopen(rfd, "r"))
    ctl = s.controller
    assert s.backend.keyboard is not None
    h.run_until(ctl, lambda: ctl.state == "placing")
    os.write(wfd, b"p")
    # the keyboard thread reads the key in wall time: tick slowly while waiting, so that a
    # late turn of that thread costs seconds, not the rest of the shift
    deadline = time.monotonic() + 30
    while ctl.state != "paused" and time.monotonic() < deadline:
        h.step(ctl)
        time.sleep(0.02)
    assert ctl.state == "paused" and ctl.pause_reasons == {"operator"}
    os.write(wfd, b"r")
    deadline = time.monotonic() + 30
    while ctl.state == "paused" and time.monotonic() < deadline:
        h.step(ctl)
        time.sleep(0.02)
    h.run_until(ctl, lambda: ctl.state == "placing", max_s=120, what="placing again")
    os.close(wfd)


def test_station_file_errors_name_the_file_and_the_key(cfg):
    with pytest.raises(ConfigError, match=r"st\.toml: buttons\.keys\.x: unknown button"):
        parse_station({"buttons": {"keys": {"x": "op:nope"}}}, "st.toml", cfg)
    with pytest.raises(ConfigError, match=r"st\.toml: hmi\.token: .*off this machine"):
        parse_station({"hmi": {"host": "0.0.0.0"}}, "st.toml", cfg)
    with pytest.raises(ConfigError, match=r"st\.toml: controller\.fresh_s: expected a number"):
        parse_station({"controller": {"fresh_s": "soon"}}, "st.toml", cfg)
    with pytest.raises(ConfigError, match=r"st\.toml: buttons\.di\.9x: expected a digital"):
        parse_station({"buttons": {"di": {"9x": "pause"}}}, "st.toml", cfg)
    from drivers.ur import URConfigError

    with pytest.raises(URConfigError, match=r"st\.toml: robot\.stale_after_s"):
        parse_station({"robot": {"stale_after_s": -1}}, "st.toml", cfg)
    ok = parse_station({"hmi": {"host": "0.0.0.0", "token": "x" * 20},
                        "buttons": {"di": {"4": "pause"}}}, "st.toml", cfg)
    assert ok.buttons.di == {4: "pause"} and ok.hmi.token == "x" * 20
    keys = default_keys(cfg)
    assert keys["1"] == cfg.human.areas[0].button and keys["p"] == "pause"
