"""Drawing a random cell and writing it as commented TOML (the generator's core).

Plain numpy and text, nothing of ``runtime``: :func:`runtime.config.load_scenario` reaches it for
``gen:<seed>`` without an import circle. The public API is :mod:`runtime.cellgen`.

Every choice comes from ``numpy.random.default_rng(seed)``, in a fixed order, so the same seed
gives the same file byte for byte (with the same numpy). Values are rounded when drawn (3
decimals for metres, 1 for seconds), and every check (reach, spacing, clearances) is made on the
rounded values, which are the ones the file holds.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass, field

import numpy as np

# ----------------------------------------------------------------------------- the ranges
# The robot (a UR5e on its table; frame: robot base, x forward, y left, z up, metres)
REACH_M = 0.85  # the UR5e's reach from the base
REACH_MARGIN_M = 0.05  # every approach point at most REACH_M - REACH_MARGIN_M from the base
TABLE_Z_M = 0.05  # height of the pick point and the boxes above the robot base
SPEED_MPS = (0.20, 0.25)  # collaborative TCP speed (ISO/TS 15066 practice: <= 250 mm/s)
ACCEL_MPS2 = 0.8
APPROACH_M = (0.12, 0.18)
GRIP_S = (1.0, 1.5)
FEED_S = (1.0, 3.0)
RELEASE_S = (0.8, 1.2)
HOME_M = (0.40, 0.0, 0.30)
TOOL_RAD = (3.14159, 0.0, 0.0)  # tool pointing down
# the pick point: in front of the robot
PICK_RADIUS_M = (0.45, 0.65)
PICK_ANGLE_DEG = (-45.0, 45.0)
# the boxes
N_BOXES = (3, 6)
CAPACITY = (2, 4)
BOX_MIN_RADIUS_M = 0.40  # not under the robot's shoulder
BOX_SPACING_M = 0.30  # box centres at least this far apart (horizontal): no two boxes collide
BOX_PICK_SPACING_M = 0.35  # and this far from the pick point
PATH_CLEARANCE_M = 0.20  # the straight move pick -> box passes at least this far from the base
LAYOUTS = ("sides", "scatter")
LAYOUT_P = (2 / 3, 1 / 3)  # a scattered layout mostly decides by itself (the nearest box wins)
# "sides": the boxes in mirrored pairs on the two sides of the pick direction (two side tables,
# as paper-real: a pair the same distance from the pick point, so the layout alone does not
# decide), spread evenly over an angular range off the pick direction (a box opposite the pick
# point would put the straight move through the robot's base); "scatter": anywhere reachable
SIDE_FROM_DEG = (40.0, 60.0)
SIDE_TO_DEG = (110.0, 135.0)
SIDE_JITTER_DEG = 6.0
SIDE_MIN_RADIUS_M = 0.45
SIDE_TRIES = 60  # a box of a side that fails this often: the layout is drawn again
# the operator
N_AREAS = (2, 5)
AREA_Z_M = 0.25  # centroid height above the robot base (hip on a 0.75 m robot table)
KEEP_OUT_M = (0.80, 0.95)  # the robot's table, around which the operator walks
AREA_CLEAR_OF_TABLE_M = 0.10  # an area's centre at least keep_out_m + this from the base
AREA_SPACING_M = 0.60
AREA_PICK_SPACING_M = 0.75  # the operator does not work at the pick point
AREA_BOX_SPACING_M = 0.35  # nor on a box
BESIDE_BOX_M = (0.40, 0.65)  # a shared area beside a box: this far from it
BESIDE_BOX_TURN_DEG = 35.0  # off the base-box direction by up to this much
BESIDE_PATH_AT = (0.3, 0.7)  # beside a path: at this fraction of the straight move pick -> box
BESIDE_PATH_M = (0.45, 0.70)  # and this far from it, on the side away from the base
AWAY_RADIUS_M = (1.8, 2.4)  # an area outside the workspace
KIND_P = {"box": 0.4, "path": 0.3, "away": 0.3}  # the first area is never "away"
TEMPO_S = (4.0, 35.0)  # the cell's typical dwell, log-uniform
DWELL_SPREAD = 0.4  # each area's shortest dwell: tempo * exp(U(-spread, spread))
DWELL_LO_S = (2.0, 45.0)  # clipped to this
DWELL_RATIO = (1.2, 2.0)  # longest dwell = shortest * U(ratio)
DWELL_MAX_S = 60.0
CYCLE_P, UNIFORM_P = 0.2, 0.2  # the mixing weight: 0 (a fixed cycle), 1 (uniform), else U(0, 1)
WALK_MPS = (0.7, 1.2)
GOAL_SIGMA_M = (0.05, 0.15)
MIDPOINT_SIGMA_M = (0.10, 0.25)
JITTER_M = (0.01, 0.05)
DETOUR_RADIUS_M = (1.3, 1.6)  # the walk around the table goes behind the robot (away from the
DETOUR_TURN_DEG = 20.0  # pick point), off the opposite direction by up to this much
# the safety function
SAFETY_KINDS = ("staircase", "staircase-planar", "ssm")
STAIR_LEVELS = (3, 5)
STAIR_STOP_M = (0.40, 0.70)  # s = 0 below this distance
STAIR_FULL_M = (1.20, 1.80)  # s = 1 beyond this one
SSM_STOP_M = (0.30, 0.60)
SSM_BAND_M = (0.80, 1.30)  # d_full_m = d_stop_m + this
SSM_REACTION_S = (0.20, 0.60)
# the cell
TASKS_PER_RUN = 40
BOX_REPLACE_S = 10.0
MAX_TRIES = 400  # rejection sampling per box / area (then the whole layout is drawn again)


def max_box_radius_m(approach_m: float) -> float:
    """The horizontal radius at which a box's approach point is REACH_M - REACH_MARGIN_M from
    the base (rounded down to the millimetre)."""
    r = math.sqrt((REACH_M - REACH_MARGIN_M) ** 2 - (TABLE_Z_M + approach_m) ** 2)
    return math.floor(r * 1000.0) / 1000.0


def segment_distance_m(a, b, p=(0.0, 0.0)) -> float:
    """Horizontal distance from ``p`` to the segment a-b."""
    a, b, p = (np.asarray(v, dtype=float)[:2] for v in (a, b, p))
    d = b - a
    L2 = float(d @ d)
    t = 0.0 if L2 == 0 else min(1.0, max(0.0, float((p - a) @ d) / L2))
    return float(np.linalg.norm(a + t * d - p))


# ----------------------------------------------------------------------------- the draw


def _u(rng: np.random.Generator, lo_hi: tuple[float, float], nd: int) -> float:
    v = round(float(rng.uniform(*lo_hi)), nd)
    return 0.0 if v == 0 else v


def _polar(r: float, deg: float) -> tuple[float, float]:
    a = math.radians(deg)
    x, y = round(r * math.cos(a), 3), round(r * math.sin(a), 3)
    return (0.0 if x == 0 else x, 0.0 if y == 0 else y)


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass
class Area:
    name: str
    kind: str  # "box", "path" or "away"
    xy: tuple[float, float]
    dwell: tuple[float, float]
    ref: int | None = None  # the box beside which (kind box) or to whose path (kind path)
    note: str = ""


@dataclass
class Cell:
    seed: int
    speed: float
    approach: float
    grip: float
    feed: float
    release: float
    pick: tuple[float, float]
    pick_r: float
    pick_deg: float
    layout: str
    layout_note: str
    boxes: list[tuple[float, float]]
    box_notes: list[str]
    capacities: list[int]
    r_max: float
    areas: list[Area]
    tempo: float
    cycle: list[int]
    weight: float
    transitions: list[list[int]]  # thousandths, rows sum to 1000
    walk: float
    goal_sigma: float
    mid_sigma: float
    jitter: float
    start_area: int
    keep_out: float
    detour: tuple[float, float]
    detour_note: str
    safety: str
    safety_values: dict = field(default_factory=dict)


def _approach_dist(xy, approach: float) -> float:
    return math.sqrt(xy[0] ** 2 + xy[1] ** 2 + (TABLE_Z_M + approach) ** 2)


def _box_ok(xy, boxes, pick, pick_above, approach, r_max) -> bool:
    r = math.hypot(*xy)
    if not (BOX_MIN_RADIUS_M <= r <= r_max):
        return False
    if _approach_dist(xy, approach) > REACH_M - REACH_MARGIN_M:
        return False
    if math.dist(xy, pick) < BOX_PICK_SPACING_M:
        return False
    if any(math.dist(xy, b) < BOX_SPACING_M for b in boxes):
        return False
    return segment_distance_m(pick_above, xy) >= PATH_CLEARANCE_M


def _draw_boxes(rng, layout, n, pick, pick_deg, approach, r_max):
    """(note, positions, notes) or None when the rejection sampling gave up."""
    boxes: list[tuple[float, float]] = []
    notes: list[str] = []
    if layout == "sides":
        m = (n + 1) // 2  # slots on a side; an odd count leaves one box without its mirror
        lone = +1 if rng.uniform() < 0.5 else -1
        a0, a1 = _u(rng, SIDE_FROM_DEG, 1), _u(rng, SIDE_TO_DEG, 1)
        note = (f"sides: the boxes in mirrored pairs on the two sides of the pick direction "
                f"(two side tables: each pair the same distance from the pick point), {m} slots "
                f"a side spread evenly from {a0:.1f} deg (drawn {_r(SIDE_FROM_DEG)}) to "
                f"{a1:.1f} deg (drawn {_r(SIDE_TO_DEG)}) off the pick direction, each angle "
                f"moved by U(-{SIDE_JITTER_DEG:g}, {SIDE_JITTER_DEG:g}) deg, each radius "
                f"U({SIDE_MIN_RADIUS_M:.2f}, {r_max:.3f}) m"
                + (f"; the odd box without a mirror on the {'left' if lone > 0 else 'right'} "
                   "(drawn: either, 1/2 each)" if n % 2 else ""))
        for k in range(m):
            centre = a0 + (a1 - a0) * (k + 0.5) / m
            sides = (+1, -1) if 2 * k + 1 < n else (lone,)
            for _ in range(SIDE_TRIES):
                off = round(centre + rng.uniform(-SIDE_JITTER_DEG, SIDE_JITTER_DEG), 1)
                r = _u(rng, (SIDE_MIN_RADIUS_M, r_max), 3)
                pair = [(side, round(_wrap_deg(pick_deg + side * off), 1)) for side in sides]
                xys = [_polar(r, deg) for _, deg in pair]
                if all(_box_ok(xy, boxes + xys[:i], pick, pick, approach, r_max)
                       for i, xy in enumerate(xys)):
                    break
            else:
                return None
            for (side, deg), xy in zip(pair, xys, strict=True):
                boxes.append(xy)
                notes.append(f"{'left' if side > 0 else 'right'} side: {off:.1f} deg off the "
                             f"pick direction (angle {deg:.1f} deg), radius {r:.3f} m")
    else:
        note = (f"scatter: each box at a radius U({BOX_MIN_RADIUS_M:.2f}, {r_max:.3f}) m and an "
                "angle U(-180, 180) deg, drawn again until it is clear of the others and of the "
                "pick point")
        for _ in range(n):
            for _ in range(MAX_TRIES):
                r = _u(rng, (BOX_MIN_RADIUS_M, r_max), 3)
                deg = _u(rng, (-180.0, 180.0), 1)
                xy = _polar(r, deg)
                if _box_ok(xy, boxes, pick, pick, approach, r_max):
                    break
            else:
                return None
            boxes.append(xy)
            notes.append(f"radius {r:.3f} m, angle {deg:.1f} deg")
    return note, boxes, notes


def _area_ok(xy, areas, boxes, pick, r_min) -> bool:
    return (math.hypot(*xy) >= r_min
            and math.dist(xy, pick) >= AREA_PICK_SPACING_M
            and all(math.dist(xy, b) >= AREA_BOX_SPACING_M for b in boxes)
            and all(math.dist(xy, a.xy) >= AREA_SPACING_M for a in areas))


def _push_out(x: float, y: float, r_min: float) -> tuple[float, float]:
    r = math.hypot(x, y)
    if r < r_min:
        f = (r_min + 0.001) / r
        x, y = x * f, y * f
    return (round(x, 3), round(y, 3))


def _draw_area_xy(rng, kind, boxes, pick, r_min):
    """(xy, ref, note) for one area of ``kind``."""
    if kind == "box":
        k = int(rng.integers(len(boxes)))
        bx, by = boxes[k]
        d = _u(rng, BESIDE_BOX_M, 3)
        turn = _u(rng, (-BESIDE_BOX_TURN_DEG, BESIDE_BOX_TURN_DEG), 1)
        a = math.atan2(by, bx) + math.radians(turn)
        xy = _push_out(bx + d * math.cos(a), by + d * math.sin(a), r_min)
        return xy, k, (f"beside box{k + 1}: {d:.3f} m from it (drawn {_r(BESIDE_BOX_M)}), "
                       f"{turn:+.1f} deg off the base-box direction (drawn "
                       f"U(-{BESIDE_BOX_TURN_DEG:g}, {BESIDE_BOX_TURN_DEG:g}))")
    if kind == "path":
        k = int(rng.integers(len(boxes)))
        f = _u(rng, BESIDE_PATH_AT, 2)
        d = _u(rng, BESIDE_PATH_M, 3)
        p = np.array(pick) + f * (np.array(boxes[k]) - np.array(pick))
        seg = np.array(boxes[k]) - np.array(pick)
        n = np.array([-seg[1], seg[0]]) / np.linalg.norm(seg)
        if n @ p < 0:
            n = -n
        q = p + d * n
        xy = _push_out(float(q[0]), float(q[1]), r_min)
        return xy, k, (f"beside the robot's path to box{k + 1}: at {f:.2f} of the straight move "
                       f"from the pick point (drawn {_r(BESIDE_PATH_AT)}), {d:.3f} m from it on "
                       f"the side away from the base (drawn {_r(BESIDE_PATH_M)})")
    r = _u(rng, AWAY_RADIUS_M, 3)
    deg = _u(rng, (-180.0, 180.0), 1)
    return _polar(r, deg), None, (f"outside the workspace: {r:.3f} m from the base (drawn "
                                  f"{_r(AWAY_RADIUS_M)}), angle {deg:.1f} deg (drawn U(-180, 180))")


def _draw_kind(rng, first: bool) -> str:
    if first:
        return "box" if rng.uniform() < KIND_P["box"] / (KIND_P["box"] + KIND_P["path"]) \
            else "path"
    u = rng.uniform()
    return "box" if u < KIND_P["box"] else ("path" if u < KIND_P["box"] + KIND_P["path"]
                                            else "away")


def _thousandths(row: np.ndarray) -> list[int]:
    """A probability row as integers summing to 1000 (largest remainder)."""
    raw = row * 1000.0
    out = np.floor(raw + 1e-9).astype(int)
    rest = 1000 - int(out.sum())
    order = np.argsort(-(raw - out), kind="stable")
    for i in order[:rest]:
        out[i] += 1
    return [int(v) for v in out]


def draw_cell(seed: int) -> Cell:
    """Every drawn quantity of the cell of ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"a cell generator seed is a non-negative integer, not {seed!r}")
    rng = np.random.default_rng(int(seed))
    speed = _u(rng, SPEED_MPS, 3)
    approach = _u(rng, APPROACH_M, 3)
    grip = _u(rng, GRIP_S, 1)
    feed = _u(rng, FEED_S, 1)
    release = _u(rng, RELEASE_S, 1)
    r_max = max_box_radius_m(approach)
    n_boxes = int(rng.integers(N_BOXES[0], N_BOXES[1] + 1))
    layout = LAYOUTS[0] if rng.uniform() < LAYOUT_P[0] else LAYOUTS[1]
    while True:  # rejection sampling: the same stream, so still the seed's one cell
        pick_r = _u(rng, PICK_RADIUS_M, 3)
        pick_deg = _u(rng, PICK_ANGLE_DEG, 1)
        pick = _polar(pick_r, pick_deg)
        drawn = _draw_boxes(rng, layout, n_boxes, pick, pick_deg, approach, r_max)
        if drawn is not None:
            break
    layout_note, boxes, box_notes = drawn
    capacities = [int(rng.integers(CAPACITY[0], CAPACITY[1] + 1)) for _ in boxes]

    keep_out = _u(rng, KEEP_OUT_M, 2)
    r_min = keep_out + AREA_CLEAR_OF_TABLE_M
    n_areas = int(rng.integers(N_AREAS[0], N_AREAS[1] + 1))
    tempo = round(math.exp(rng.uniform(math.log(TEMPO_S[0]), math.log(TEMPO_S[1]))), 1)
    areas: list[Area] = []
    for j in range(n_areas):
        kind = drawn_kind = _draw_kind(rng, j == 0)
        for attempt in range(MAX_TRIES):
            if attempt == MAX_TRIES // 2 and kind != "away" and j > 0:
                kind = "away"  # no room beside the boxes and paths any more
            xy, ref, note = _draw_area_xy(rng, kind, boxes, pick, r_min)
            if _area_ok(xy, areas, boxes, pick, r_min):
                break
        else:
            raise RuntimeError(f"cell generator seed {seed}: no room for operator area {j + 1}")
        if kind != drawn_kind:
            note = (f"{note} (drawn beside a {drawn_kind}, but no place there was clear of the "
                    f"other areas in {MAX_TRIES // 2} draws)")
        lo = round(float(np.clip(tempo * math.exp(rng.uniform(-DWELL_SPREAD, DWELL_SPREAD)),
                                 *DWELL_LO_S)), 1)
        hi = round(min(DWELL_MAX_S, lo * rng.uniform(*DWELL_RATIO)), 1)
        name = {"box": f"beside-box{(ref or 0) + 1}", "path": f"beside-path{(ref or 0) + 1}",
                "away": "away"}[kind]
        areas.append(Area(name, kind, xy, (lo, hi), ref, note))
    # unique names: a second area beside the same box gets a suffix
    seen: dict[str, int] = {}
    for a in areas:
        seen[a.name] = seen.get(a.name, 0) + 1
        if seen[a.name] > 1 or a.kind == "away":
            a.name = f"{a.name}-{seen[a.name]}"

    cycle = [int(v) for v in rng.permutation(n_areas)]
    u = rng.uniform()
    weight = 0.0 if u < CYCLE_P else (1.0 if u < CYCLE_P + UNIFORM_P
                                      else round(float(rng.uniform()), 2))
    P = np.zeros((n_areas, n_areas))
    for i in range(n_areas):
        P[cycle[i], cycle[(i + 1) % n_areas]] = 1.0
    U = (np.ones((n_areas, n_areas)) - np.eye(n_areas)) / (n_areas - 1)
    transitions = [_thousandths(row) for row in (1.0 - weight) * P + weight * U]

    walk = _u(rng, WALK_MPS, 2)
    goal_sigma = _u(rng, GOAL_SIGMA_M, 3)
    mid_sigma = _u(rng, MIDPOINT_SIGMA_M, 3)
    jitter = _u(rng, JITTER_M, 3)
    start_area = int(rng.integers(n_areas))
    dr = _u(rng, DETOUR_RADIUS_M, 2)
    dturn = _u(rng, (-DETOUR_TURN_DEG, DETOUR_TURN_DEG), 1)
    ddeg = round(_wrap_deg(pick_deg + 180.0 + dturn), 1)
    detour = _polar(dr, ddeg)
    detour_note = (f"{dr:.2f} m from the base (drawn {_r(DETOUR_RADIUS_M)}) at {ddeg:.1f} deg: "
                   f"opposite the pick point, turned {dturn:+.1f} deg (drawn "
                   f"U(-{DETOUR_TURN_DEG:g}, {DETOUR_TURN_DEG:g}))")

    safety = SAFETY_KINDS[int(rng.integers(len(SAFETY_KINDS)))]
    if safety.startswith("staircase"):
        n_lv = int(rng.integers(STAIR_LEVELS[0], STAIR_LEVELS[1] + 1))
        stop = _u(rng, STAIR_STOP_M, 2)
        full = _u(rng, STAIR_FULL_M, 2)
        levels = [round(v, 2) for v in np.linspace(0.0, 1.0, n_lv)]
        thresholds = [round(float(v), 2) for v in np.linspace(stop, full, n_lv - 1)]
        sv = {"levels": levels, "thresholds_m": thresholds, "stop": stop, "full": full}
    else:
        d_stop = _u(rng, SSM_STOP_M, 2)
        band = _u(rng, SSM_BAND_M, 2)
        sv = {"d_stop_m": d_stop, "d_full_m": round(d_stop + band, 2), "band": band,
              "reaction_time_s": _u(rng, SSM_REACTION_S, 2)}
    return Cell(seed=int(seed), speed=speed, approach=approach, grip=grip, feed=feed,
                release=release, pick=pick, pick_r=pick_r, pick_deg=pick_deg, layout=layout,
                layout_note=layout_note, boxes=boxes, box_notes=box_notes,
                capacities=capacities, r_max=r_max, areas=areas, tempo=tempo, cycle=cycle,
                weight=weight, transitions=transitions, walk=walk, goal_sigma=goal_sigma,
                mid_sigma=mid_sigma, jitter=jitter, start_area=start_area, keep_out=keep_out,
                detour=detour, detour_note=detour_note, safety=safety, safety_values=sv)


# ----------------------------------------------------------------------------- the file


def _f(v: float, nd: int = 3) -> str:
    s = f"{v:.{nd}f}"
    return s[1:] if s.startswith("-") and float(s) == 0 else s


def _xyz(x: float, y: float, z: float) -> str:
    return f"[{_f(x)}, {_f(y)}, {_f(z)}]"


def _r(lo_hi) -> str:
    return f"U({lo_hi[0]:g}, {lo_hi[1]:g})"


def cell_toml(c: Cell) -> str:
    """The cell ``c`` as a commented TOML document (what ``hrc-cell scenarios generate``
    writes)."""
    n_b, n_a = len(c.boxes), len(c.areas)
    kinds = [a.kind for a in c.areas]
    shared = sum(k != "away" for k in kinds)
    dwell_mid = [0.5 * (a.dwell[0] + a.dwell[1]) for a in c.areas]
    mix = ("a fixed cycle" if c.weight == 0 else
           "uniform among the other areas" if c.weight == 1 else
           f"a cycle blended with uniform (weight {c.weight:.2f})")
    safety_name = {"staircase": "staircase (3d distance)",
                   "staircase-planar": "staircase (planar distance)",
                   "ssm": "speed-and-separation (with the operator's speed)"}[c.safety]
    L: list[str] = []
    add = L.append

    def note(text: str) -> None:
        L.extend(textwrap.wrap(text, width=99, initial_indent="# ", subsequent_indent="# ",
                               break_on_hyphens=False))

    note(f"gen-{c.seed}: a cell drawn by the cell generator (runtime/cellgen) from seed "
         f"{c.seed}; `hrc-cell scenarios generate --seed {c.seed}` writes this file again, "
         f"byte for byte, and `--scenario gen:{c.seed}` loads it without a file. Not a real "
         "cell: a random but plausible one, for measuring the method on cells nobody tuned it "
         "for. Every drawn quantity says what was drawn and from which range: U(a, b) uniform, "
         "U{a..b} a uniform integer.")
    note("Frame: robot base, x forward, y to the robot's left, z up, metres.")
    note(f"In short: {n_b} boxes ({c.layout}), {n_a} operator areas ({shared} shared: "
         f"{kinds.count('box')} beside a box, {kinds.count('path')} beside a path; "
         f"{kinds.count('away')} away), dwell {min(a.dwell[0] for a in c.areas):.1f}-"
         f"{max(a.dwell[1] for a in c.areas):.1f} s (typical {c.tempo:.1f} s), next operation: "
         f"{mix}, {safety_name}.")
    add("")
    add("[cell]")
    add(f'name = "gen-{c.seed}"')
    add(f'description = "generated: {n_b} boxes ({c.layout}), {n_a} areas ({shared} shared), '
        f'dwell ~{np.median(dwell_mid):.0f} s, {c.safety}"')
    add("dt_s = 0.1")
    add("variant = 1             # 1: a full box is replaced at once; 2: all boxes replaced when "
        "all full")
    add(f"tasks_per_run = {TASKS_PER_RUN}")
    add(f"box_replace_s = {BOX_REPLACE_S:.1f}    # variant 2: the operator replaces all boxes")
    add("")
    add("[robot]")
    add('model = "UR5e"')
    add(f"speed_mps = {_f(c.speed)}       # drawn {_r(SPEED_MPS)}")
    add(f"accel_mps2 = {ACCEL_MPS2}")
    add(f"approach_height_m = {_f(c.approach)}   # drawn {_r(APPROACH_M)}")
    add(f"grip_dwell_s = {c.grip:.1f}      # drawn {_r(GRIP_S)}")
    add(f"pick_feed_s = {c.feed:.1f}       # drawn {_r(FEED_S)}")
    add(f"release_dwell_s = {c.release:.1f}   # drawn {_r(RELEASE_S)}")
    add(f"tool_orientation_rad = [{TOOL_RAD[0]}, {TOOL_RAD[1]}, {TOOL_RAD[2]}]   # tool pointing "
        "down")
    add(f"home_position_m = {_xyz(*HOME_M)}")
    add("")
    add("[robot.pick]")
    note(f"{math.hypot(*c.pick):.3f} m from the base (drawn {_r(PICK_RADIUS_M)}) at "
         f"{c.pick_deg:.1f} deg (drawn {_r(PICK_ANGLE_DEG)}), in front of the robot")
    add(f"position_m = {_xyz(c.pick[0], c.pick[1], TABLE_Z_M)}")
    add("")
    note(f"{n_b} boxes (drawn U{{{N_BOXES[0]}..{N_BOXES[1]}}}), the layout drawn from "
         f"sides {LAYOUT_P[0]:.2f} / scatter {LAYOUT_P[1]:.2f}: {c.layout_note}. Every approach "
         "point (box + approach_height_m) "
         f"within {REACH_M - REACH_MARGIN_M:.2f} m of the base (the UR5e's reach {REACH_M} m, "
         f"margin {REACH_MARGIN_M} m: horizontal radius <= {c.r_max:.3f} m), every box at least "
         f"{BOX_MIN_RADIUS_M} m from the base, {BOX_SPACING_M} m from the others and "
         f"{BOX_PICK_SPACING_M} m from the pick point; the straight move from the pick point "
         f"passes at least {PATH_CLEARANCE_M} m from the base. Capacities drawn "
         f"U{{{CAPACITY[0]}..{CAPACITY[1]}}}.")
    for k, (xy, bnote, cap) in enumerate(zip(c.boxes, c.box_notes, c.capacities, strict=True)):
        add("")
        add("[[robot.boxes]]")
        add(f'name = "box{k + 1}"')
        note(f"{bnote}; approach point {_approach_dist(xy, c.approach):.3f} m from the base, "
             f"{math.dist(xy, c.pick):.3f} m from the pick point, path clearance "
             f"{segment_distance_m(c.pick, xy):.3f} m")
        add(f"position_m = {_xyz(xy[0], xy[1], TABLE_Z_M)}")
        add(f"capacity = {cap}")
    add("")
    add("[human]")
    add(f"walk_speed_mps = {c.walk:.2f}         # drawn {_r(WALK_MPS)}")
    add(f"goal_sigma_m = {_f(c.goal_sigma)}         # drawn {_r(GOAL_SIGMA_M)}")
    add(f"path_midpoint_sigma_m = {_f(c.mid_sigma)}  # drawn {_r(MIDPOINT_SIGMA_M)}")
    add(f"jitter_m = {_f(c.jitter)}             # drawn {_r(JITTER_M)}")
    note(f"The next operation: a cycle through the areas in the order "
         f"{' -> '.join(str(j + 1) for j in c.cycle)} -> ... (a random permutation) blended "
         f"with uniform among the other areas by the weight {c.weight:.2f} (drawn: 0 with "
         f"probability {CYCLE_P}, 1 with probability {UNIFORM_P}, else U(0, 1)): {mix}. Zero "
         "diagonal, rows sum to 1.")
    rows = [", ".join(f"{v / 1000:.3f}" for v in row) for row in c.transitions]
    add("transitions = [" + (",\n               ".join(f"[{r}]" for r in rows)) + "]")
    add(f"start_area = {c.start_area}          # drawn U{{0..{n_a - 1}}}")
    note(f"The robot's table is in the way: a walk whose straight line passes within keep_out_m "
         f"(drawn {_r(KEEP_OUT_M)}) of the base goes around it through detour_m, "
         f"{c.detour_note}.")
    add(f"keep_out_m = {c.keep_out:.2f}")
    add(f"detour_m = [{_f(c.detour[0])}, {_f(c.detour[1])}]")
    add("")
    note(f"{n_a} operator areas (drawn U{{{N_AREAS[0]}..{N_AREAS[1]}}}), the kind of each drawn: "
         f"beside a box {KIND_P['box']}, beside a path {KIND_P['path']}, away {KIND_P['away']} "
         f"(the first one is never away). Centroid {AREA_Z_M} m above the base; every area at "
         f"least keep_out_m + {AREA_CLEAR_OF_TABLE_M} m from the base, {AREA_SPACING_M} m from "
         f"the others, {AREA_PICK_SPACING_M} m from the pick point and {AREA_BOX_SPACING_M} m "
         f"from every box (drawn again until it is; an area beside a box or a path too close to "
         f"the base is moved out to keep_out_m + {AREA_CLEAR_OF_TABLE_M} m). Dwell: the cell's "
         f"typical dwell {c.tempo:.1f} s (drawn log-uniform in U({TEMPO_S[0]:g}, "
         f"{TEMPO_S[1]:g})); each area's shortest = typical * exp(U(-{DWELL_SPREAD}, "
         f"{DWELL_SPREAD})) clipped to [{DWELL_LO_S[0]:g}, {DWELL_LO_S[1]:g}], its longest = "
         f"shortest * {_r(DWELL_RATIO)}, at most {DWELL_MAX_S:g} s.")
    for j, a in enumerate(c.areas):
        add("")
        add("[[human.areas]]")
        add(f'name = "{a.name}"')
        where = "" if a.kind == "away" else f"; {math.hypot(*a.xy):.3f} m from the base"
        note(f"area {j + 1}: {a.note}{where}")
        add(f"position_m = {_xyz(a.xy[0], a.xy[1], AREA_Z_M)}")
        add(f"dwell_s = [{a.dwell[0]:.1f}, {a.dwell[1]:.1f}]")
        add(f"shared = {'false' if a.kind == 'away' else 'true'}")
    add("")
    add("[safety]")
    sv = c.safety_values
    if c.safety.startswith("staircase"):
        n_lv = len(sv["levels"])
        note(f"The kind drawn from {' / '.join(SAFETY_KINDS)} (1/3 each): {c.safety}. {n_lv} "
             f"levels (drawn U{{{STAIR_LEVELS[0]}..{STAIR_LEVELS[1]}}}) evenly from s = 0 to 1; "
             f"s = 0 below {sv['stop']:.2f} m (drawn {_r(STAIR_STOP_M)}), s = 1 beyond "
             f"{sv['full']:.2f} m (drawn {_r(STAIR_FULL_M)}), the thresholds between evenly "
             "spaced.")
        add('kind = "staircase"')
        add("levels = [" + ", ".join(f"{v:.2f}" for v in sv["levels"]) + "]")
        add("thresholds_m = [" + ", ".join(f"{v:.2f}" for v in sv["thresholds_m"]) + "]")
        add(f'distance = "{"planar" if c.safety.endswith("planar") else "3d"}"')
    else:
        note(f"The kind drawn from {' / '.join(SAFETY_KINDS)} (1/3 each): ssm, the separation "
             "left after the operator's travel in the reaction time at their speed: s = clip((d "
             "- v_h * reaction_time_s - d_stop_m) / (d_full_m - d_stop_m), 0, 1); d_stop_m drawn "
             f"{_r(SSM_STOP_M)}, d_full_m = d_stop_m + {sv['band']:.2f} (drawn {_r(SSM_BAND_M)}), "
             f"reaction_time_s drawn {_r(SSM_REACTION_S)}.")
        add('kind = "ssm"')
        add(f"d_stop_m = {sv['d_stop_m']:.2f}")
        add(f"d_full_m = {sv['d_full_m']:.2f}")
        add(f"reaction_time_s = {sv['reaction_time_s']:.2f}")
        add('distance = "3d"')
    add("")
    note("No [learning] table: the product chooses its own model settings on this cell.")
    add("[scheduler]")
    add('policy = "greedy"')
    add("mc_budget_s = 4.0")
    add("mc_discount = 0.9")
    add("mc_max_depth = 4")
    return "\n".join(L) + "\n"


# ----------------------------------------------------------------------------- by name

GENERATED_PREFIX = "gen:"


def generated_seed(name: str) -> int | None:
    """The seed of a generated cell's name (``gen:<seed>``), None for any other name; a
    ``gen:`` name without a non-negative integer raises ValueError."""
    s = str(name)
    if not s.startswith(GENERATED_PREFIX):
        return None
    tail = s[len(GENERATED_PREFIX):]
    if not tail.isdigit():
        raise ValueError(f"a generated cell is named gen:<seed> with a non-negative integer "
                         f"seed (e.g. gen:10003), not {s!r}")
    return int(tail)


def source_bytes(source) -> bytes:
    """The bytes a cell was read from: its file's, or a generated cell's text (``gen:<seed>``,
    drawn again from the seed). For :func:`runtime.config.cell_origin`, the data set's copy of
    its cell and a session's manifest."""
    s = str(source)
    if s.startswith(GENERATED_PREFIX):
        return generated_cell_text(s).encode("utf-8")
    with open(s, "rb") as f:
        return f.read()


def generated_cell_text(name: str) -> str:
    """The TOML text of the generated cell ``gen:<seed>``."""
    seed = generated_seed(name)
    if seed is None:
        raise ValueError(f"{name!r} is not a generated cell's name (gen:<seed>)")
    return cell_toml(draw_cell(seed))


def scenario_of_cell_name(cell_name: str) -> str | None:
    """What ``--scenario`` takes for a generated cell's name: ``gen-5`` -> ``gen:5`` (a model or
    a data set records the cell's name; this finds the cell again without its data set), None
    for any other name."""
    s = str(cell_name)
    tail = s[len("gen-"):] if s.startswith("gen-") else ""
    return f"{GENERATED_PREFIX}{int(tail)}" if tail.isdigit() else None
