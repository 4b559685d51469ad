"""Shared synthetic recordings for the perception tests (written once per test session).

Small resolution (320x240) and short clips keep the suite fast; the 640x480 figures are in
``bench/perception.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_backends.synthetic_camera import (
    FrameSpec,
    Person,
    RecordingTruth,
    SyntheticCameraSpec,
    eased_walk,
    write_recording,
)

SMALL = SyntheticCameraSpec(width=320, height=240)


@pytest.fixture(scope="session")
def rec_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("recordings")


@pytest.fixture(scope="session")
def short_clip(rec_dir: Path) -> RecordingTruth:
    """12 frames of a standing person; frame 6 is dropped (its number is skipped)."""
    frames = [FrameSpec(people=(Person((0.1, 0.3, 0.25)),)) for _ in range(12)]
    frames[5] = FrameSpec(people=(Person((0.1, 0.3, 0.25)),), drop=True)
    return write_recording(rec_dir / "short.db3", frames, SMALL, seed=3)


@pytest.fixture(scope="session")
def walk_clip(rec_dir: Path) -> RecordingTruth:
    """A person standing, then walking 1.3 m across the view and 0.4 m towards the camera."""
    frames = eased_walk((-0.1, 0.65, 0.25), (0.3, -0.6, 0.28), 45, still_frames=8)
    return write_recording(rec_dir / "walk.db3", frames, SMALL, seed=4)
