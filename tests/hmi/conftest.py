"""A live simulated cell with its web page, for the HMI tests: the controller runs in a
background thread at a few times real time (so the page has something to show), and is
stopped and closed after the test."""

from __future__ import annotations

import threading
from dataclasses import replace

import pytest

from runtime.config import load_scenario
from runtime.controller.session import open_session
from runtime.controller.settings import HmiSettings, StationConfig


@pytest.fixture
def live(tmp_path):
    sessions = []

    def start(pace: float = 3.0, token: str = "", max_tasks: int = 200,
              scenario: str = "paper-real-calm", **kw):
        cfg = load_scenario(scenario)
        station = replace(StationConfig(), hmi=HmiSettings(port=0, token=token))
        s = open_session(cfg, station, out=tmp_path / f"data{len(sessions)}", web=True,
                         keyboard=False, autostart=True, max_tasks=max_tasks, **kw)
        s.start_web()
        th = threading.Thread(target=s.run, kwargs={"pace": pace}, daemon=True)
        th.start()
        sessions.append((s, th))
        return s

    yield start
    for s, th in sessions:
        s.controller.command("stop", "test teardown")
        th.join(10)
        s.close()


BROWSER_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=BROWSER_ARGS)
        yield b
        b.close()
