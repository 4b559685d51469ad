"""The web page's top view fits every packaged cell (headless Chromium): the base, the pick
point, the boxes and every area with the outer safety ring around it (where the rings are when
the operator works there) are inside the frame, the boxes do not overlap, and no label covers
another label, a box, the base, the pick point or an area's mark."""

from __future__ import annotations

import pytest

from runtime.config import scenario_names

pytestmark = pytest.mark.timeout(120)

GEOMETRY = """() => {
    const r = e => { const b = e.getBBox(); return {x: b.x, y: b.y, w: b.width, h: b.height}; };
    const svg = document.getElementById('topview');
    return {
        W: +svg.getAttribute('width'), H: +svg.getAttribute('height'), k: tv.k,
        ring_m: tv.ring_m, extent_m: tv.extent_m,
        rings: [...document.querySelectorAll('.tv-ring')].map(c => +c.getAttribute('r')),
        labels: [...svg.querySelectorAll('text.tv-label')].map(t => ({text: t.textContent,
                                                                      ...r(t)})),
        boxes: [...svg.querySelectorAll('g[data-box] > rect:first-child')].map(r),
        base: r(document.getElementById('tv-base')),
        pick: r(document.getElementById('tv-pick')),
        areas: [...svg.querySelectorAll('.tv-area')].map(c => ({cx: +c.getAttribute('cx'),
                                                               cy: +c.getAttribute('cy'),
                                                               ...r(c)})),
    };
}"""


def _overlap(a: dict, b: dict) -> float:
    w = min(a["x"] + a["w"], b["x"] + b["w"]) - max(a["x"], b["x"])
    h = min(a["y"] + a["h"], b["y"] + b["h"]) - max(a["y"], b["y"])
    return w * h if w > 0 and h > 0 else 0.0


def _inside(a: dict, W: float, H: float, tol: float = 0.5) -> bool:
    return (a["x"] >= -tol and a["y"] >= -tol and a["x"] + a["w"] <= W + tol
            and a["y"] + a["h"] <= H + tol)


@pytest.mark.parametrize("name", scenario_names())
def test_the_top_view_fits_the_cell_and_its_labels_do_not_overlap(name, live, browser,
                                                                  tmp_path):
    s = live(pace=3.0, scenario=name)
    cfg = s.controller.cfg
    page = browser.new_page()
    page.goto(s.hmi.url)
    page.wait_for_function("document.getElementById('tv-op') !== null", timeout=30_000)
    g = page.evaluate(GEOMETRY)
    W, H, k = g["W"], g["H"], g["k"]
    names = [b.name for b in cfg.robot.boxes] + [a.name for a in cfg.human.areas]
    assert sorted(lb["text"] for lb in g["labels"]) == sorted(names)
    assert len(g["boxes"]) == len(cfg.robot.boxes) and len(g["areas"]) == len(cfg.human.areas)
    # the rings are drawn at the map's scale, the outer one is the extent's
    assert g["ring_m"] == pytest.approx(max(g["rings"]) / k)
    assert g["ring_m"] > 0.4
    # everything inside the frame; the outer ring around each area too
    for what in [*g["labels"], *g["boxes"], g["base"], g["pick"], *g["areas"]]:
        assert _inside(what, W, H), (name, what)
    ring_px = g["ring_m"] * k
    for a in g["areas"]:
        ring = {"x": a["cx"] - ring_px, "y": a["cy"] - ring_px, "w": 2 * ring_px,
                "h": 2 * ring_px}
        assert _inside(ring, W, H), (name, "the outer ring at an area", a)
    # the map is not drawn small: the cell's extent fills the frame in one direction
    e = g["extent_m"]
    assert max((e["x1"] - e["x0"]) * k / W, (e["y1"] - e["y0"]) * k / H) == pytest.approx(1)
    # nothing overlaps what it must not
    for i, a in enumerate(g["boxes"]):
        for b in g["boxes"][i + 1:]:
            assert _overlap(a, b) == 0, (name, "boxes", a, b)
    marks = [*g["boxes"], g["base"], g["pick"], *g["areas"]]
    for i, lb in enumerate(g["labels"]):
        for other in g["labels"][i + 1:]:
            assert _overlap(lb, other) < 0.5, (name, lb, other)
        for m in marks:
            assert _overlap(lb, m) < 0.5, (name, lb, m)
    page.locator("#topview").screenshot(path=str(tmp_path / f"topview-{name}.png"))
