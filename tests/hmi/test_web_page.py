"""The operator's web page in headless Chromium (Debian's chromium driven by Playwright):
an operation button press reaches the controller, the status shows, pause/resume work."""

from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.timeout(120)


def test_pressing_an_operation_button_reaches_the_controller(live, browser, wait_until):
    s = live(pace=3.0)
    ctl = s.controller
    page = browser.new_page()
    page.goto(s.hmi.url)
    page.wait_for_function("document.getElementById('state').textContent !== '\u2026'",
                           timeout=10_000)
    ops = [a.name for a in ctl.cfg.human.areas]
    assert page.locator("button.op").all_inner_texts() == ops
    j = (ctl.h_op + 1) % len(ops) if ctl.h_op is not None else 0
    page.click(f"#op-{ops[j]}")
    wait_until(lambda: ctl.h_op == j, 5, "the press to reach the controller")
    page.wait_for_function(f"document.getElementById('op').textContent === '{ops[j]}'",
                           timeout=5_000)
    ev = [e for e in ctl.recent_events if e["kind"] == "button" and e.get("source") == "web"]
    assert ev and ev[-1]["op"] == j
    assert "current" in page.get_attribute(f"#op-{ops[j]}", "class")
    # status: state, s, tasks, one prediction row per box
    state = page.inner_text("#state")
    assert state in ("homing", "picking", "selecting", "placing", "idle")
    assert page.locator("#preds tbody tr").count() == len(ctl.cfg.robot.boxes)
    page.wait_for_function("document.getElementById('s').textContent !== '-'", timeout=5_000)
    assert ctl.fit is None and page.inner_text("#fit") == "no model"  # a collect run


def test_pause_and_resume_from_the_page_and_the_live_plot(live, browser, wait_until):
    s = live(pace=4.0)
    ctl = s.controller
    page = browser.new_page()
    page.goto(s.hmi.url)
    wait_until(lambda: ctl.state in ("picking", "placing"), 10, "the cell to work")
    page.click("#btn-pause")
    wait_until(lambda: ctl.state == "paused", 5, "pause")
    page.wait_for_function("document.getElementById('state').textContent === 'paused'",
                           timeout=5_000)
    assert "operator" in page.inner_text("#reasons")
    page.click("#btn-resume")
    wait_until(lambda: ctl.state != "paused", 5, "resume")
    # the s plot has been drawn: a green curve on the canvas
    wait_until(lambda: len(ctl.history) > 20, 20, "some history")
    time.sleep(0.5)
    green = page.evaluate("""() => {
        const c = document.getElementById('plot');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (d[i + 1] > 120 && d[i] < 100 && d[i + 2] < 140 && d[i + 3] > 0) n++;
        return n; }""")
    assert green > 50


def test_the_page_with_a_token(live, browser, wait_until):
    token = "t0ken-for-the-test-123456"
    s = live(pace=3.0, token=token)
    page = browser.new_page()
    r = page.goto(s.hmi.url.split("?")[0])
    assert r.status == 401
    page.goto(s.hmi.url)  # with ?token=
    page.wait_for_function("document.getElementById('state').textContent !== '\u2026'",
                           timeout=10_000)
    page.click("#btn-pause")
    wait_until(lambda: s.controller.state == "paused", 5, "pause with the token")


def test_the_top_view_follows_the_operator_and_the_chosen_box(live, browser, wait_until):
    """The page's top view (SVG) draws the layout once and moves the operator, the TCP and the
    chosen box's outline as the controller reports them."""
    s = live(pace=8.0)
    ctl = s.controller
    page = browser.new_page()
    page.goto(s.hmi.url)
    page.wait_for_function("document.getElementById('tv-op') !== null", timeout=10_000)
    names = [b.name for b in ctl.cfg.robot.boxes]
    assert page.locator("#topview g[data-box]").count() == len(names)
    assert page.locator("#topview .tv-ring").count() == len(ctl.cfg.safety.thresholds_m)
    read = """() => {
        const op = document.getElementById('tv-op'), g = document.querySelector('.chosen-box');
        return {op: op.getAttribute('visibility') === 'visible'
                    ? [+op.getAttribute('cx'), +op.getAttribute('cy')] : null,
                chosen: g ? g.dataset.box : null,
                ring: [+document.querySelector('.tv-ring').getAttribute('cx')]}; }"""
    seen_op, seen_box = set(), set()
    start = ctl.tasks_done
    while ctl.tasks_done < start + 3:  # three tasks: at least two boxes chosen in turn
        v = page.evaluate(read)
        if v["op"] is not None:
            seen_op.add(tuple(round(c) for c in v["op"]))
            assert abs(v["ring"][0] - v["op"][0]) < 1e-6  # the rings go with the operator
        if v["chosen"]:
            seen_box.add(v["chosen"])
        page.wait_for_timeout(100)
        assert not ctl.finished
    assert len(seen_op) > 3  # the operator moved on the page
    assert len(seen_box) >= 2 and seen_box <= set(names)
    # and what the page shows is what the controller says, once the page has polled again
    def shown() -> bool:
        snap = ctl.snapshot(history=False)
        return page.evaluate(read)["chosen"] == (snap["box"] or snap["last_box"])

    wait_until(shown, 5, "the page to show the chosen box")
    page.screenshot(path=str(s.out / "topview.png"))
