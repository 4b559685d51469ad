"""The HMI with a model registry (runtime/learning/learner.py): the status line, the HTTP
endpoints of the Retrain and Roll back buttons, and the page's card showing the running
model, the retraining and the last decision and why."""

from __future__ import annotations

import http.client
import json

import pytest

from runtime.hmi.status import format_status

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def small_registry(tmp_path_factory):
    from runtime.collect import collect
    from runtime.config import load_scenario
    from runtime.learning.registry import Registry
    from runtime.learning.train import train_from_dataset

    cfg = load_scenario("paper-real")
    d = tmp_path_factory.mktemp("small-model")
    collect(cfg, 10.0, d / "data", seed=5, progress=False)
    train_from_dataset(d / "data", cfg, d / "model")
    reg = Registry.create(d / "registry", cfg)
    reg.promote(reg.add(d / "model", cfg=cfg), by="test")
    return reg


def _post(s, path: str, body: dict):
    conn = http.client.HTTPConnection("127.0.0.1", s.hmi.port, timeout=10)
    conn.request("POST", path, json.dumps(body), {"Host": f"127.0.0.1:{s.hmi.port}",
                                                  "Origin": f"http://127.0.0.1:{s.hmi.port}",
                                                  "Content-Type": "application/json"})
    r = conn.getresponse()
    out = r.status, json.loads(r.read())
    conn.close()
    return out


def test_the_status_line_shows_the_model_and_the_retraining():
    snap = {"t_s": 1.0, "state": "placing", "tasks_done": 3, "policy": "greedy",
            "pause_reasons": [], "warnings": {}, "learning": {
                "running": "m0003", "staged": None, "last": None, "job": {
                    "id": "m0004", "stage": "training", "fraction": 0.42}}}
    line = format_status(snap, width=300)
    assert "model=m0003" in line and "retrain=m0004:training:42%" in line
    snap["learning"] = {"running": "m0003", "staged": "m0004", "job": None,
                        "last": {"model": "m0004", "verdict": "promoted"}}
    line = format_status(snap, width=300)
    assert "model=m0003->m0004" in line and "last=m0004:promoted" in line


def test_retrain_and_rollback_buttons(live, browser, small_registry, wait_until):
    plain = live(pace=5.0)
    code, r = _post(plain, "/api/retrain", {})
    assert code == 501 and "--registry" in r["error"]
    s = live(pace=5.0, registry=small_registry.root, scenario="paper-real")  # the registry's cell
    ln = s.learner
    page = browser.new_page()
    page.goto(s.hmi.url)
    page.wait_for_function("document.getElementById('model-running').textContent === "
                           "'m0001'", timeout=10_000)
    code, r = _post(s, "/api/rollback", {})
    assert code == 400 and "nothing to roll back to" in r["error"]
    # the button: a retraining on the few seconds recorded so far is refused by its process
    # (too little data), which the page reports as the last decision, with why
    page.click("#btn-retrain")
    wait_until(lambda: ln.status()["retrains"] == 1, 30, "the retraining to start")
    wait_until(lambda: ln.status()["last"] is not None, 240, "the retraining to end")
    last = ln.status()["last"]
    assert last["verdict"] == "failed" and "refused" in last["why"] and "min of data" in \
        last["why"]
    page.wait_for_function("document.getElementById('model-last').textContent.includes("
                           "'m0002 failed: refused')", timeout=10_000)
    assert page.inner_text("#model-running") == "m0001"
    assert small_registry.current() == "m0001"
    # a rollback that succeeds: a second model promoted (as `hrc-cell models promote` does,
    # from another process's side of the registry) is swapped in; the page's button goes back
    m3 = small_registry.add(small_registry.model_dir("m0001"), by="test")
    small_registry.promote(m3, by="test")
    wait_until(lambda: ln.running_id == m3, 120, "the promoted model to be swapped in")
    page.wait_for_function(f"document.getElementById('model-running').textContent === "
                           f"'{m3}'", timeout=30_000)
    page.click("#btn-rollback")
    page.wait_for_function("document.getElementById('message').textContent.includes("
                           "'rolling back to m0001')", timeout=30_000)
    assert small_registry.current() == "m0001"
    rb = [e for e in small_registry.log() if e["event"] == "rollback"]
    assert [(e["model"], e["from"], e["by"]) for e in rb] == [("m0001", m3, "operator (web page)")]
    wait_until(lambda: ln.running_id == "m0001", 120, "the rollback at a task boundary")
    page.wait_for_function("document.getElementById('model-running').textContent === "
                           "'m0001'", timeout=30_000)
