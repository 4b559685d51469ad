"""The cell generator (runtime/cellgen): every seed gives a valid, reachable cell that says in its
file what was drawn, the same seed the same bytes; `gen:<seed>` loads it wherever a scenario is
taken, and a data set recorded on it finds it again."""

from __future__ import annotations

import json
import math
import re
import tomllib

import numpy as np
import pytest

from drivers.ur.kinematics import URKinematics
from runtime.cellgen import (
    HELDOUT_SEEDS,
    TUNING_SEEDS,
    draw_cell,
    generate_cell_toml,
    generated_config,
)
from runtime.cellgen import draw as D
from runtime.config import ConfigError, cell_origin, load_config, load_scenario
from runtime.dataset import DatasetError, dataset_cell, read_meta
from sim_backends.human import SimHuman

SEEDS = list(TUNING_SEEDS)[:200]  # by count: the first 200 tuning seeds


def _xy(p) -> np.ndarray:
    return np.asarray(p, dtype=float)[:2]


def test_the_seed_ranges_are_split() -> None:
    assert TUNING_SEEDS == range(1, 1000) and HELDOUT_SEEDS == range(10000, 11000)
    assert not set(TUNING_SEEDS) & set(HELDOUT_SEEDS)


@pytest.mark.parametrize("seed", SEEDS)
def test_every_seed_gives_a_valid_reachable_cell(seed: int) -> None:
    text = generate_cell_toml(seed)
    doc = tomllib.loads(text)
    assert "learning" not in doc  # the product chooses its own model settings
    assert doc["scheduler"]["policy"] == "greedy"
    cfg = generated_config(seed)
    assert cfg.name == f"gen-{seed}" and cfg.source == f"gen:{seed}"
    assert cfg.variant == 1 and cfg.tasks_per_run == 40 and cfg.dt_s == 0.1
    r = cfg.robot
    assert r.model == "UR5e" and 0.2 <= r.speed_mps <= 0.25
    # reach: every approach point (and the pick point's) within 0.85 m, with 5 cm to spare
    pick = np.array(r.pick_position_m)
    boxes = cfg.action_goals()
    up = np.array([0.0, 0.0, r.approach_height_m])
    for p in [pick, *boxes]:
        assert np.linalg.norm(p + up) <= D.REACH_M - D.REACH_MARGIN_M + 1e-9
        assert np.linalg.norm(p[:2]) >= D.BOX_MIN_RADIUS_M - 1e-9
    # 3-6 boxes, clear of each other and of the pick point, capacities 2-4
    assert 3 <= len(boxes) <= 6
    assert all(2 <= b.capacity <= 4 for b in r.boxes)
    for i, a in enumerate(boxes):
        assert np.linalg.norm(a[:2] - pick[:2]) >= D.BOX_PICK_SPACING_M - 1e-9
        for b in boxes[i + 1:]:
            assert np.linalg.norm(a[:2] - b[:2]) >= D.BOX_SPACING_M - 1e-9
        # the straight move pick -> box keeps clear of the robot's base
        assert D.segment_distance_m(pick, a) >= D.PATH_CLEARANCE_M - 1e-9
    # 2-5 areas, at least one shared (beside a box or a path), all off the robot's table
    h = cfg.human
    assert 2 <= len(h.areas) <= 5
    assert any(a.shared for a in h.areas)
    for j, a in enumerate(h.areas):
        xy = _xy(a.position_m)
        assert np.linalg.norm(xy) >= h.keep_out_m + D.AREA_CLEAR_OF_TABLE_M - 1e-9
        assert np.linalg.norm(xy - pick[:2]) >= D.AREA_PICK_SPACING_M - 1e-9
        assert min(np.linalg.norm(xy - b[:2]) for b in boxes) >= D.AREA_BOX_SPACING_M - 1e-9
        for b in h.areas[j + 1:]:
            assert np.linalg.norm(xy - _xy(b.position_m)) >= D.AREA_SPACING_M - 1e-9
        # operations from a few seconds to a minute
        lo, hi = a.dwell_s
        assert D.DWELL_LO_S[0] <= lo <= hi <= D.DWELL_MAX_S
    # the next operation: row-stochastic, never the same area again
    T = h.transitions
    assert T.shape == (len(h.areas),) * 2 and (T >= 0).all()
    assert np.allclose(T.sum(axis=1), 1.0, atol=1e-9) and np.all(np.diag(T) == 0)
    assert 0 <= h.start_area < len(h.areas)
    assert h.detour_m is not None and np.linalg.norm(h.detour_m) > h.keep_out_m
    s = cfg.safety
    assert (s.kind, s.distance) in {("staircase", "3d"), ("staircase", "planar"), ("ssm", "3d")}
    if s.kind == "staircase":
        assert s.levels[0] == 0.0 and s.levels[-1] == 1.0
        assert D.STAIR_STOP_M[0] <= s.thresholds_m[0] and s.thresholds_m[-1] <= D.STAIR_FULL_M[1]
    else:
        assert D.SSM_STOP_M[0] <= s.d_stop_m < s.d_full_m and s.reaction_time_s > 0


@pytest.mark.parametrize("seed", SEEDS[:40])
def test_the_file_states_what_was_drawn(seed: int) -> None:
    """Each `key = value  # drawn U(a, b)` holds a value in its stated range; the summary at
    the top counts what the file holds."""
    text = generate_cell_toml(seed)
    cfg = generated_config(seed)
    checked = 0
    for line in text.splitlines():
        m = re.match(r"^(\w+) = ([-\d.]+)\s+# drawn U\(([-\d.]+), ([-\d.]+)\)$", line)
        if m:
            v, a, b = (float(m.group(i)) for i in (2, 3, 4))
            assert a <= v <= b, line
            checked += 1
        m = re.match(r"^(\w+) = (\d+)\s+# drawn U\{(\d+)\.\.(\d+)\}$", line)
        if m:
            v, a, b = (int(m.group(i)) for i in (2, 3, 4))
            assert a <= v <= b, line
            checked += 1
    assert checked >= 10
    flat = " ".join(ln[2:] for ln in text.splitlines() if ln.startswith("# "))
    m = re.search(r"In short: (\d) boxes \((\w+)\), (\d) operator areas \((\d) shared", flat)
    assert m is not None
    assert int(m.group(1)) == len(cfg.robot.boxes) == len(text.split("[[robot.boxes]]")) - 1
    assert m.group(2) == draw_cell(seed).layout
    assert int(m.group(3)) == len(cfg.human.areas)
    assert int(m.group(4)) == sum(a.shared for a in cfg.human.areas)
    assert re.search(rf"{len(cfg.robot.boxes)} boxes \(drawn U\{{3\.\.6\}}\)", flat)
    assert re.search(rf"{len(cfg.human.areas)} operator areas \(drawn U\{{2\.\.5\}}\)", flat)
    # every area says of what kind it is, and its name says so too
    c = draw_cell(seed)
    for a, ca in zip(cfg.human.areas, c.areas, strict=True):
        assert a.name == ca.name and a.name.startswith(
            {"box": "beside-box", "path": "beside-path", "away": "away"}[ca.kind])
        assert a.shared == (ca.kind != "away")


def test_the_spread_of_cells_is_wide() -> None:
    """Over the first 200 tuning seeds every box count, area count, layout, area kind, safety
    function and both ends of the operator's habits (a fixed cycle, uniform) occur, and the
    typical dwell ranges from busy to calm."""
    cells = [draw_cell(s) for s in SEEDS]
    assert {len(c.boxes) for c in cells} == {3, 4, 5, 6}
    assert {len(c.areas) for c in cells} == {2, 3, 4, 5}
    assert {c.layout for c in cells} == set(D.LAYOUTS)
    assert {c.safety for c in cells} == set(D.SAFETY_KINDS)
    assert {a.kind for c in cells for a in c.areas} == {"box", "path", "away"}
    w = np.array([c.weight for c in cells])
    assert (w == 0).sum() >= 20 and (w == 1).sum() >= 20 and ((w > 0) & (w < 1)).sum() >= 80
    tempo = np.array([c.tempo for c in cells])
    assert (tempo < 8).sum() >= 30 and (tempo > 20).sum() >= 30


@pytest.mark.parametrize("seed", SEEDS[:30])
def test_every_pose_on_the_robot_s_moves_has_a_joint_solution(seed: int) -> None:
    cfg = generated_config(seed)
    kin = URKinematics("UR5e")
    r = cfg.robot
    up = np.array([0.0, 0.0, r.approach_height_m])
    pick = np.array(r.pick_position_m)
    for b in cfg.action_goals():
        for p in [pick, pick + up, b, b + up,
                  *(pick + up + f * (b - pick) for f in np.linspace(0.1, 0.9, 9))]:
            kin.ik([*p, *r.tool_orientation_rad])  # raises IKError when out of reach


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_the_simulated_operator_does_what_the_file_says(seed: int) -> None:
    """A simulated hour of the operator alone: each operation's work at its area lasts within
    its dwell_s, the next operation is one the transitions allow, a fixed cycle is followed."""
    cfg = generated_config(seed)
    h = SimHuman(cfg.human, np.random.default_rng(0))
    T = cfg.human.transitions
    ops, t, dt, walking = [cfg.human.start_area], 0.0, 0.1, False
    dwells = 0
    for _ in range(36000):
        t += dt
        h.step(t, dt)
        for ev in h.pop_events():
            assert T[ops[-1], ev.op] > 0
            ops.append(ev.op)
        if walking and not h.walking:  # arrived: the work's end is drawn from dwell_s
            lo, hi = cfg.human.areas[h.op].dwell_s
            assert lo - 1e-9 <= h.work_end_s - t <= hi + 1e-9
            dwells += 1
        walking = h.walking
    assert dwells >= 30 and len(set(ops)) == len(cfg.human.areas)
    if draw_cell(seed).weight == 0:
        nxt = {int(i): int(np.argmax(T[i])) for i in range(len(T))}
        assert all(b == nxt[a] for a, b in zip(ops[:-1], ops[1:], strict=False))


def test_the_same_seed_gives_the_same_bytes_another_seed_another_file() -> None:
    texts = {s: generate_cell_toml(s) for s in SEEDS[:50]}
    assert all(generate_cell_toml(s) == t for s, t in list(texts.items())[:10])
    assert len(set(texts.values())) == len(texts)
    assert generate_cell_toml(10003) != generate_cell_toml(3)


@pytest.mark.parametrize("seed", [3, 7, 11])
def test_the_simulator_runs_a_generated_cell(seed: int) -> None:
    from runtime.episode import EpisodeRunner
    from runtime.scheduling import make_policy

    cfg = generated_config(seed)
    er = EpisodeRunner(cfg, seed=0, policy_factory=lambda e: make_policy("random", cfg, seed=0))
    res = er.run(6)
    assert len(res.tasks) == 6
    assert all(t.exec_time_s > t.pick_s > 0 for t in res.tasks)
    s = np.array(res.s_samples)
    assert ((s >= 0) & (s <= 1)).all()
    assert {t.box for t in res.tasks} <= set(range(len(cfg.robot.boxes)))


def test_load_scenario_takes_a_generated_cell_by_name(tmp_path) -> None:
    cfg = load_scenario("gen:5")
    assert cfg.name == "gen-5" and len(cfg.robot.boxes) == len(generated_config(5).robot.boxes)
    # the text written out loads to the same cell through load_config
    p = tmp_path / "gen5.toml"
    p.write_text(generate_cell_toml(5))
    f = load_config(p)
    assert f.name == cfg.name and f.robot == cfg.robot and f.safety == cfg.safety
    assert np.array_equal(f.human.transitions, cfg.human.transitions)
    assert f.human.areas == cfg.human.areas and f.learning == cfg.learning
    for bad in ("gen:x", "gen:-1", "gen:"):
        with pytest.raises(ConfigError) as e:
            load_scenario(bad)
        assert bad in str(e.value) and "gen:<seed>" in str(e.value)


def test_the_cli_writes_the_cell(tmp_path, capsys) -> None:
    from runtime.cli import main

    out = tmp_path / "cell.toml"
    assert main(["scenarios", "generate", "--seed", "12", "--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == generate_cell_toml(12)
    capsys.readouterr()
    assert main(["scenarios", "generate", "--seed", "12"]) == 0
    assert capsys.readouterr().out == generate_cell_toml(12)
    assert main(["scenarios", "generate", "--seed", "-4"]) == 2
    assert "non-negative integer" in capsys.readouterr().err
    assert main(["scenarios"]) == 0  # the listing as before
    listed = capsys.readouterr().out
    assert "paper-real " in listed and "gen-" not in listed


def test_a_dataset_recorded_on_a_generated_cell_finds_it_again(tmp_path) -> None:
    from runtime.collect import collect

    cfg = load_scenario("gen:10003")
    origin = cell_origin(cfg)
    assert origin["path"] == "gen:10003" and origin["packaged"] is False
    d = tmp_path / "data"
    assert collect(cfg, 0.5, d, seed=1, progress=False) >= 300
    meta = read_meta(d)
    assert meta["cell"] == origin and meta["scenario"] == "gen-10003"
    assert (d / "cell.toml").read_text(encoding="utf-8") == generate_cell_toml(10003)
    again = dataset_cell(d)
    assert again.name == "gen-10003" and again.source == "gen:10003"
    assert again.robot == cfg.robot
    # the generator draws another cell for that seed now (a new version): the data set's copy
    # is the cell it was recorded on
    copy = d / "cell.toml"
    old = copy.read_text(encoding="utf-8").replace('name = "gen-10003"', 'name = "gen-old"')
    copy.write_text(old, encoding="utf-8")
    import hashlib

    meta["cell"]["sha256"] = hashlib.sha256(old.encode()).hexdigest()
    (d / "meta.json").write_text(json.dumps(meta))
    notes: list[str] = []
    was = dataset_cell(d, note=notes.append)
    assert was.name == "gen-old" and was.source == str(copy)
    assert notes and "the generator draws another cell for gen:10003 now" in notes[0]
    copy.unlink()
    with pytest.raises(DatasetError, match="no copy"):
        dataset_cell(d)


def test_held_out_cells_are_valid_too() -> None:
    """Validity only (nothing is chosen on them): the benchmark's cells load and are within
    reach."""
    for seed in list(HELDOUT_SEEDS)[:20]:
        cfg = generated_config(seed)
        up = np.array([0.0, 0.0, cfg.robot.approach_height_m])
        assert all(np.linalg.norm(b + up) <= D.REACH_M for b in cfg.action_goals())
        assert math.isclose(float(cfg.human.transitions.sum()), len(cfg.human.areas))


def test_the_random_policy_sees_slowdowns_on_most_cells() -> None:
    """The operator is near the robot's boxes and paths often enough to slow it: the random
    policy's mean s over 10 tasks is below 0.9 on at least 8 of the first 10 tuning seeds (all
    of them measured 0.43-0.79 here, bench/cellgen.py), and the cells differ."""
    from runtime.episode import EpisodeRunner
    from runtime.scheduling import make_policy

    means, exec_s = [], []
    for seed in SEEDS[:10]:
        cfg = generated_config(seed)
        res = EpisodeRunner(cfg, seed=0, policy_factory=lambda e, c=cfg: make_policy(
            "random", c, seed=0)).run(10)
        means.append(float(np.mean(res.s_samples)))
        exec_s.append(float(np.mean([t.exec_time_s for t in res.tasks])))
    assert sum(m < 0.9 for m in means) >= 8 and np.median(means) < 0.8
    assert max(exec_s) - min(exec_s) > 5.0 and max(means) - min(means) > 0.2


def test_every_command_taking_a_scenario_takes_a_generated_one(tmp_path, capsys) -> None:
    from runtime.cellgen import GENERATED_PREFIX
    from runtime.cli import main
    from runtime.config import GENERATED_PREFIX as CONFIG_PREFIX

    assert GENERATED_PREFIX == CONFIG_PREFIX == "gen:"
    assert main(["collect", "--scenario", "gen:10003", "--minutes", "0.2", "--out",
                 str(tmp_path / "d")]) == 0
    assert read_meta(tmp_path / "d")["cell"]["path"] == "gen:10003"
    assert main(["evaluate", "--scenario", "gen:10003", "--policies", "random,reactive",
                 "--runs", "1", "--tasks", "2"]) == 0
    assert "gen-10003" in capsys.readouterr().out
    assert main(["collect", "--scenario", "gen:ten", "--minutes", "0.2", "--out",
                 str(tmp_path / "e")]) == 2
    assert "gen:ten" in capsys.readouterr().err


def test_a_generated_cell_s_name_leads_back_to_it() -> None:
    from runtime.cellgen import generated_seed, scenario_name, scenario_of_cell_name

    assert scenario_of_cell_name("gen-10003") == scenario_name(10003) == "gen:10003"
    assert generated_seed("gen:10003") == 10003 and generated_seed("paper-real") is None
    assert scenario_of_cell_name("paper-real") is None and scenario_of_cell_name("gen-x") is None
    cfg = load_scenario(scenario_of_cell_name(generated_config(42).name))
    assert cfg.robot == generated_config(42).robot
