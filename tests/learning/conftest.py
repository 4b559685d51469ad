"""Shared set-up of the continuous-learning tests: a model of the simulated paper-real cell,
a registry holding it, and a session of the cell running with that registry, whose world
can be frozen while the learner works (so that what a test sees does not depend on how fast
the retraining process runs)."""

from __future__ import annotations

import hashlib
import time
from dataclasses import replace
from pathlib import Path

import pytest

from runtime.config import load_scenario
from runtime.controller.session import open_session
from runtime.controller.settings import StationConfig
from runtime.learning.registry import Registry
from runtime.learning.settings import LearningSettings

LEARNER_TIMEOUT_S = 600.0  # a bound on waiting for a retraining process, not a budget


@pytest.fixture(scope="session")
def cell_model(tmp_path_factory):
    """(model dir, data dir, cfg): 60 min of random-policy paper-real data (seed 3), and the
    model `hrc-cell train` makes of them."""
    from runtime.collect import collect
    from runtime.learning.train import train_from_dataset

    cfg = load_scenario("paper-real")
    d = tmp_path_factory.mktemp("cell-model")
    collect(cfg, 60.0, d / "data", seed=3, progress=False)
    train_from_dataset(d / "data", cfg, d / "model")
    return d / "model", d / "data", cfg


@pytest.fixture
def registry(tmp_path, cell_model):
    """A registry whose current model is ``cell_model``'s (m0001)."""
    model, _, cfg = cell_model
    reg = Registry.create(tmp_path / "registry", cfg)
    reg.promote(reg.add(model, cfg=cfg), by="test")
    return reg


def learning_station(reg: Registry, **learning) -> StationConfig:
    return replace(StationConfig(), learning=replace(LearningSettings(), registry=str(reg.root),
                                                     **learning))


@pytest.fixture
def learning_session(tmp_path, cell_model):
    made = []

    def make(reg: Registry, seed: int = 2, **kw):
        _, _, cfg = cell_model
        station = kw.pop("station", None) or learning_station(reg)
        s = open_session(cfg, station, backend="sim", mode="execute", policy="greedy",
                         out=tmp_path / f"live{len(made)}", seed=seed, web=False,
                         keyboard=False, autostart=True, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def wait_learner(learner, what: str = "the learner") -> None:
    """Freeze the caller (the simulated world) until the learner is idle."""
    deadline = time.monotonic() + LEARNER_TIMEOUT_S
    while learner.busy:
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: still busy after {LEARNER_TIMEOUT_S:.0f} s: "
                                 f"{learner.status()}")
        time.sleep(0.02)


def wait_for(pred, what: str):
    """Freeze the caller until ``pred()`` (the learner's thread acting), bounded."""
    deadline = time.monotonic() + LEARNER_TIMEOUT_S
    while not (v := pred()):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {LEARNER_TIMEOUT_S:.0f} s")
        time.sleep(0.02)
    return v


def tree_digest(d: Path) -> str:
    """A digest of every file under ``d`` (names and bytes)."""
    h = hashlib.sha256()
    for p in sorted(Path(d).rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(d)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture
def lh():
    """The helpers above, for the test modules (importlib mode cannot import conftest)."""
    import types

    return types.SimpleNamespace(learning_station=learning_station, wait_learner=wait_learner,
                                 wait_for=wait_for, tree_digest=tree_digest)
