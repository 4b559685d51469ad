"""The HMI server's HTTP rules (no browser): localhost only, the token, JSON only, same
origin, clear errors, policy switching at a task boundary."""

from __future__ import annotations

import http.client
import json

import pytest

from runtime.hmi.web import HmiError, HmiServer


def _req(s, method, path, body=None, headers=None):
    """A request as the page makes it (a POST carries the page's Origin, as browsers send it);
    ``headers`` change or (value None) remove those."""
    conn = http.client.HTTPConnection("127.0.0.1", s.hmi.port, timeout=10)
    h = {"Host": f"127.0.0.1:{s.hmi.port}"}
    if method == "POST":
        h["Origin"] = f"http://127.0.0.1:{s.hmi.port}"
    if body is not None:
        h["Content-Type"] = "application/json"
    h.update(headers or {})
    h = {k: v for k, v in h.items() if v is not None}
    conn.request(method, path, None if body is None else json.dumps(body), h)
    r = conn.getresponse()
    data = r.read()
    conn.close()
    try:
        return r.status, json.loads(data)
    except json.JSONDecodeError:
        return r.status, data.decode()


def test_status_and_buttons_over_http(live, wait_until):
    s = live(pace=3.0)
    code, st = _req(s, "GET", "/api/status")
    assert code == 200 and st["cell"] == "paper-real-calm" and st["backend"] == "sim"
    assert {"state", "s", "predictions", "boxes", "history", "warnings"} <= set(st)
    wait_until(lambda: s.controller.state in ("picking", "placing"), 30, "the cell to work")
    code, r = _req(s, "POST", "/api/button", {"button": "pause"})
    assert code == 200 and r["ok"]
    wait_until(lambda: s.controller.state == "paused", 20, "the pause")
    code, r = _req(s, "POST", "/api/button", {"button": "op:nope"})
    assert code == 400 and "unknown button 'op:nope'" in r["error"]
    code, r = _req(s, "POST", "/api/button", {"button": 3})
    assert code == 400 and "expected a string" in r["error"]
    code, r = _req(s, "GET", "/nothing")
    assert code == 404


def test_requests_a_browser_should_not_make_are_refused(live, wait_until):
    s = live(pace=3.0)
    port = s.hmi.port
    pressed = []
    press = s.backend.web_buttons.press
    s.backend.web_buttons.press = lambda name: pressed.append(name) or press(name)
    # DNS rebinding: a page on another name resolving to 127.0.0.1, whatever the method
    for method, body in (("GET", None), ("POST", {"button": "stop"}), ("PUT", None),
                         ("DELETE", None), ("HEAD", None)):
        code, r = _req(s, method, "/api/button" if body else "/api/status", body,
                       headers={"Host": f"evil.example:{port}"})
        assert code == 403, method
        if method != "HEAD":
            assert "loopback" in r["error"]
    code, r = _req(s, "PUT", "/api/button")
    assert code == 405 and "PUT not allowed" in r["error"]
    # a form post from another site (text/plain needs no CORS preflight)
    code, r = _req(s, "POST", "/api/button", headers={"Content-Type": "text/plain"})
    assert code == 415
    # the page's origin is scheme, host and port: each of them wrong is another origin
    for origin in ("http://evil.example", f"https://127.0.0.1:{port}", "http://127.0.0.1:1",
                   f"http://localhost:{port}", f"http://127.0.0.2:{port}", "http://127.0.0.1",
                   f"ftp://127.0.0.1:{port}", f"http://127.0.0.1:{port}/x", "garbage"):
        code, r = _req(s, "POST", "/api/button", {"button": "stop"},
                       headers={"Origin": origin})
        assert code == 403 and "cross-origin" in r["error"], origin
    # a POST without an Origin (or a sandboxed frame's "null") is refused: browsers send one
    for origin in (None, "null"):
        code, r = _req(s, "POST", "/api/button", {"button": "stop"},
                       headers={"Origin": origin})
        assert code == 403 and "Origin" in r["error"], origin
    assert pressed == []  # none of the refused requests reached the buttons
    wait_until(lambda: s.controller.state in ("picking", "placing"), 30, "the cell to work")
    code, r = _req(s, "POST", "/api/button", {"button": "pause"})
    assert code == 200 and pressed == ["pause"]
    # the buttons are taken in order: had a refused stop gone through, the cell would have
    # stopped before it paused
    wait_until(lambda: s.controller.state == "paused", 30, "the pause")
    code, st = _req(s, "GET", "/api/status")
    assert st["state"] == "paused"
    # the default port of the scheme is the port when neither says one
    from runtime.hmi.web import _same_origin

    assert _same_origin("http://127.0.0.1", "127.0.0.1") and \
        _same_origin("http://127.0.0.1:80", "127.0.0.1") and \
        _same_origin("http://[::1]:8765", "[::1]:8765") and \
        not _same_origin("https://127.0.0.1:443", "127.0.0.1")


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


def test_switching_policy_from_the_page_takes_effect_at_the_next_task(live, tmp_path,
                                                                     wait_until):
    s = live(pace=20.0)
    ctl = s.controller
    code, r = _req(s, "POST", "/api/policy", {"policy": "round-robin"})
    assert code == 200 and "next task" in r["message"]
    wait_until(lambda: ctl.policy.name == "round-robin", 60, "the switch at a task boundary")
    assert ctl.mode == "execute"
    code, r = _req(s, "POST", "/api/policy", {"policy": "greedy"})
    assert code == 400 and "needs a trained model" in r["error"]
    code, r = _req(s, "POST", "/api/policy", {"policy": "greedy", "model": str(tmp_path)})
    assert code == 400 and "model.json" in r["error"] and "not a model directory" in r["error"]
    code, r = _req(s, "POST", "/api/policy", {"policy": "bogus"})
    assert code == 400 and "unknown policy" in r["error"]
    assert ctl.policy.name == "round-robin"  # a refused switch changes nothing
