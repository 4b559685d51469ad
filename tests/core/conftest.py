import pytest


@pytest.fixture(scope="session")
def trained_model(tmp_path_factory):
    """A model trained on 60 minutes of simulated paper-real data (seeded)."""
    from runtime.collect import collect
    from runtime.config import load_scenario
    from runtime.learning.train import train_from_dataset

    cfg = load_scenario("paper-real-calm")
    d = tmp_path_factory.mktemp("model")
    collect(cfg, 60.0, d / "data", seed=3, progress=False)
    train_from_dataset(d / "data", cfg, d / "model", horizon_s=14.0)
    return d / "model", cfg


@pytest.fixture(scope="session")
def busy_model(tmp_path_factory):
    """The busy paper-real's own model (motion inputs, place-time target) on 60 minutes of
    simulated data (seeded)."""
    from runtime.collect import collect
    from runtime.config import load_scenario
    from runtime.learning.train import train_from_dataset

    cfg = load_scenario("paper-real")
    d = tmp_path_factory.mktemp("busy")
    collect(cfg, 60.0, d / "data", seed=3, progress=False)
    train_from_dataset(d / "data", cfg, d / "model")
    return d / "model", cfg


@pytest.fixture(scope="session")
def own_cell_text() -> str:
    """The text of a cell file of the integrator's: paper-real renamed my-cell, one box moved
    (tests/core/test_own_cell.py, test_cell_of.py)."""
    from runtime.config import scenario_path

    text = scenario_path("paper-real").read_text()
    text = text.replace('name = "paper-real"', 'name = "my-cell"')
    text = text.replace("position_m = [0.10, 0.65, 0.05]", "position_m = [0.05, 0.65, 0.05]")
    assert "[0.05, 0.65, 0.05]" in text
    return text
