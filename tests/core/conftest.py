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
