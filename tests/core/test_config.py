"""Config loading: the packaged scenarios load, and bad files name the file and the key."""

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config, load_scenario, scenario_names


def test_packaged_scenarios_load():
    assert {"paper-real", "paper-real-calm", "paper-sim"} <= set(scenario_names())
    real = load_scenario("paper-real")
    assert real.n_actions == 4 and len(real.human.areas) == 3
    assert real.safety.levels == (0.0, 0.25, 0.5, 0.75, 1.0)
    assert real.safety.thresholds_m == (0.6, 0.8, 1.2, 1.6)
    assert real.human.goal_sigma_m == 0.1
    sim = load_scenario("paper-sim")
    assert sim.n_actions == 10
    assert sim.safety.thresholds_m[-1] == 2.0 and sim.human.goal_sigma_m == 0.05
    assert sim.human.path_midpoint_sigma_m == 0.25


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "cell.toml"
    p.write_text(text)
    return p


def _real_text() -> str:
    from runtime.config import scenario_path

    return scenario_path("paper-real-calm").read_text()


def test_missing_key_names_file_and_key(tmp_path):
    text = _real_text().replace("speed_mps = 0.23", "")
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and "robot.speed_mps" in str(e.value)
    assert "missing" in str(e.value)


def test_wrong_type_names_the_key(tmp_path):
    text = _real_text().replace("capacity = 3", 'capacity = "three"', 1)
    with pytest.raises(ConfigError, match=r"robot\.boxes\[0\]\.capacity: expected an integer"):
        load_config(_write(tmp_path, text))


def test_unknown_scheduler_policy_names_the_key(tmp_path):
    text = _real_text().replace('policy = "greedy"', 'policy = "gredy"', 1)
    with pytest.raises(ConfigError, match=r"cell\.toml: scheduler\.policy: expected one of"):
        load_config(_write(tmp_path, text))


def test_learning_split_is_one_of_two(tmp_path):
    assert load_scenario("paper-real").learning.split == "random"
    text = _real_text().replace("[learning]\n", '[learning]\nsplit = "blocked"\n', 1)
    assert load_config(_write(tmp_path, text)).learning.split == "blocked"
    text = _real_text().replace("[learning]\n", '[learning]\nsplit = "by-day"\n', 1)
    with pytest.raises(ConfigError, match=r"cell\.toml: learning\.split: expected one of"):
        load_config(_write(tmp_path, text))


def test_thresholds_must_match_levels(tmp_path):
    text = _real_text().replace("thresholds_m = [0.6, 0.8, 1.2, 1.6]", "thresholds_m = [0.6, 0.8]")
    with pytest.raises(ConfigError, match=r"safety\.thresholds_m: expected 4 thresholds"):
        load_config(_write(tmp_path, text))


def test_unknown_key_is_refused(tmp_path):
    text = _real_text().replace("[safety]", "[safety]\nthreshold = 3")
    with pytest.raises(ConfigError, match=r"safety\.threshold: unknown key"):
        load_config(_write(tmp_path, text))


def test_syntax_error_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"\(syntax\)"):
        load_config(_write(tmp_path, "[cell\nname = 1"))
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="is not a packaged scenario"):
        load_scenario("no-such-scenario")


def test_transition_matrix_validated(tmp_path):
    text = _real_text().replace('transitions = "uniform-other"', "transitions = [[1.0, 0.0]]")
    with pytest.raises(ConfigError, match=r"human\.transitions: expected a 3x3 matrix"):
        load_config(_write(tmp_path, text))


def test_variant_switch():
    cfg = load_scenario("paper-real")
    assert cfg.with_variant(2).variant == 2
    with pytest.raises(ConfigError):
        cfg.with_variant(3)


def test_learning_layer_grid_is_distinct_positive_counts(tmp_path):
    assert load_scenario("paper-real").learning.layer_grid == ()
    text = _real_text().replace("[learning]\n", "[learning]\nlayer_grid = [5, 6, 7]\n", 1)
    assert load_config(_write(tmp_path, text)).learning.layer_grid == (5, 6, 7)
    for bad, why in (("[5, 5]", "distinct"), ("[0, 3]", "integers >= 1"),
                     ('["5"]', "an array of integers"), ("5", "an array of integers")):
        text = _real_text().replace("[learning]\n", f"[learning]\nlayer_grid = {bad}\n", 1)
        with pytest.raises(ConfigError, match=rf"cell\.toml: learning\.layer_grid: expected {why}"):
            load_config(_write(tmp_path, text))


def test_learning_ema_decay_is_below_one(tmp_path):
    assert load_scenario("paper-real").learning.ema_decay == 0.0
    assert load_scenario("paper-sim").learning.ema_decay == 0.99
    text = _real_text().replace("[learning]\n", "[learning]\nema_decay = 0.9\n", 1)
    assert load_config(_write(tmp_path, text)).learning.ema_decay == 0.9
    for bad, why in (("1.0", "a number < 1.0"), ("-0.1", "a number >= 0.0"),
                     ('"0.9"', "a number")):
        text = _real_text().replace("[learning]\n", f"[learning]\nema_decay = {bad}\n", 1)
        with pytest.raises(ConfigError, match=rf"cell\.toml: learning\.ema_decay: expected {why}"):
            load_config(_write(tmp_path, text))
