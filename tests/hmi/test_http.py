"""The HMI server's HTTP rules (no browser): localhost only, the token, JSON only, same
origin, clear errors, policy switching at a task boundary."""

from __future__ import annotations

import http.client
import json
import time

import pytest

from runtime.hmi.web import HmiError, HmiServer


def _req(s, method, path, body=None, headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", s.hmi.port, timeout=10)
    h = {"Host": f"127.0.0.1:{s.hmi.port}"}
    if body is not None:
        h["Content-Type"] = "application/json"
    h.update(headers or {})
    conn.request(method, path, None if body is None else json.dumps(body), h)
    r = conn.getresponse()
    data = r.read()
    conn.close()
    try:
        return r.status, json.loads(data)
    except json.JSONDecodeError:
        return r.status, data.decode()


def test_status_and_buttons_over_http(live):
    s = live(pace=3.0)
    code, st = _req(s, "GET", "/api/status")
    assert code == 200 and st["cell"] == "paper-real-calm" and st["backend"] == "sim"
    assert {"state", "s", "predictions", "boxes", "history", "warnings"} <= set(st)
    deadline = time.monotonic() + 10
    while s.controller.state not in ("picking", "placing") and time.monotonic() < deadline:
        time.sleep(0.01)
    code, r = _req(s, "POST", "/api/button", {"button": "pause"})
    assert code == 200 and r["ok"]
    deadline = time.monotonic() + 5
    while s.controller.state != "paused" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert s.controller.state == "paused"
    code, r = _req(s, "POST", "/api/button", {"button": "op:nope"})
    assert code == 400 and "unknown button 'op:nope'" in r["error"]
    code, r = _req(s, "POST", "/api/button", {"button": 3})
    assert code == 400 and "expected a string" in r["error"]
    code, r = _req(s, "GET", "/nothing")
    assert code == 404


def test_requests_a_browser_should_not_make_are_refused(live):
    s = live(pace=3.0)
    # DNS rebinding: a page on another name resolving to 127.0.0.1
    code, r = _req(s, "GET", "/api/status", headers={"Host": "evil.example:80"})
    assert code == 403 and "loopback" in r["error"]
    # a form post from another site (text/plain needs no CORS preflight)
    code, r = _req(s, "POST", "/api/button", headers={"Content-Type": "text/plain"})
    assert code == 415
    code, r = _req(s, "POST", "/api/button", {"button": "stop"},
                   headers={"Origin": "http://evil.example"})
    assert code == 403 and "cross-origin" in r["error"]
    assert s.controller.state != "stopped"
    code, r = _req(s, "POST", "/api/button", {"button": "pause"},
                   headers={"Origin": f"http://127.0.0.1:{s.hmi.port}"})
    assert code == 200


def test_a_token_is_required_when_set_and_off_loopback(live):
    tok = "a-long-enough-token-0123"
    s = live(pace=3.0, token=tok)
    code, _ = _req(s, "GET", "/api/status")
    assert code == 401
    code, _ = _req(s, "GET", "/api/status", headers={"X-HRC-Token": "wrong" * 5})
    assert code == 401
    code, st = _req(s, "GET", "/api/status", headers={"X-HRC-Token": tok})
    assert code == 200 and "state" in st
    code, _ = _req(s, "GET", f"/api/status?token={tok}")
    assert code == 200
    with pytest.raises(HmiError, match="token of at least 16"):
        HmiServer(s.controller, s.backend.web_buttons, host="0.0.0.0", port=0, token="")


def test_switching_policy_from_the_page_takes_effect_at_the_next_task(live, tmp_path):
    s = live(pace=20.0)
    ctl = s.controller
    code, r = _req(s, "POST", "/api/policy", {"policy": "round-robin"})
    assert code == 200 and "next task" in r["message"]
    deadline = time.monotonic() + 30
    while ctl.policy.name != "round-robin" and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ctl.policy.name == "round-robin" and ctl.mode == "execute"
    code, r = _req(s, "POST", "/api/policy", {"policy": "greedy"})
    assert code == 400 and "needs a trained model" in r["error"]
    code, r = _req(s, "POST", "/api/policy", {"policy": "greedy", "model": str(tmp_path)})
    assert code == 400 and "model.json" in r["error"] and "not a model directory" in r["error"]
    code, r = _req(s, "POST", "/api/policy", {"policy": "bogus"})
    assert code == 400 and "unknown policy" in r["error"]
    assert ctl.policy.name == "round-robin"  # a refused switch changes nothing
