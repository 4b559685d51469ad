"""`hrc-cell camera ...` and `python -m sim_backends.synthetic_camera` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from runtime.cli import main as hrc_cell
from sim_backends.synthetic_camera import main as synth


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("cli")
    rec, ext = d / "walk.db3", d / "camera_to_robot.json"
    assert synth([str(rec), "--frames", "24", "--width", "320", "--height", "240",
                  "--extrinsics-out", str(ext)]) == 0  # fmt: skip
    return rec, ext


def _lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def test_info_and_play(synthetic, capsys) -> None:
    rec, _ = synthetic
    capsys.readouterr()
    assert hrc_cell(["camera", "info", str(rec)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["color_frames"] == 30 and info["serial"] == "SYNTH-D435I-0001"
    assert info["color_intrinsics"]["width"] == 320
    assert hrc_cell(["camera", "play", str(rec), "--max-frames", "5"]) == 0
    rows = _lines(capsys.readouterr().out)
    assert len(rows) == 6 and rows[-1] == {"frames": 5, "dropped_frames": 0}
    assert [r["frame"] for r in rows[:-1]] == sorted(r["frame"] for r in rows[:-1])


def test_track_prints_centroids_in_the_base_frame(synthetic, capsys) -> None:
    rec, ext = synthetic
    capsys.readouterr()
    rc = hrc_cell(["camera", "track", str(rec), "--extrinsics", str(ext), "--no-filter",
                   "--truth", str(rec) + ".truth.json"])  # fmt: skip
    assert rc == 0
    rows = _lines(capsys.readouterr().out)
    summary, per_frame = rows[-1], rows[:-1]
    assert summary["ok"] >= 24 and summary["error_m_max"] < 0.05
    ok = [r for r in per_frame if r["status"] == "ok"]
    assert all(r["frame_of_reference"] == "base" and len(r["position_m"]) == 3 for r in ok)


def test_without_a_calibration_the_same_physical_point_in_the_camera_frame(synthetic, capsys):
    """No transform file: the camera frame, with the image's up for the extrapolation from the
    shoulders (the default camera is level and sees the upper body only, so every frame is
    extrapolated). The centroid must be the calibrated run's point, seen from the camera."""
    import numpy as np

    from drivers.perception.extrinsics import CameraExtrinsics

    rec, ext = synthetic
    runs = {}
    for name, extra in (("base", ["--extrinsics", str(ext)]), ("camera", [])):
        capsys.readouterr()
        assert hrc_cell(["camera", "track", str(rec), "--no-filter", *extra]) == 0
        rows = _lines(capsys.readouterr().out)
        runs[name] = rows
    assert runs["camera"][-1]["frame_of_reference"] == "camera"
    assert runs["camera"][-1]["up"] == "image up (camera -y)"
    assert runs["base"][-1]["up"].startswith("robot base +z")
    T = CameraExtrinsics.load(ext)
    base = {r["frame"]: r for r in runs["base"][:-1] if r["status"] == "ok"}
    cam = {r["frame"]: r for r in runs["camera"][:-1] if r["status"] == "ok"}
    assert len(base) >= 24 and set(cam) == set(base)
    worst = 0.0
    for n, r in cam.items():
        p_base = T.camera_to_base(np.array(r["position_m"]))
        worst = max(worst, float(np.linalg.norm(p_base - np.array(base[n]["position_m"]))))
    assert worst < 0.02, worst


def test_errors_are_reported_with_the_file(synthetic, tmp_path: Path, capsys) -> None:
    rec, _ = synthetic
    assert hrc_cell(["camera", "track", str(tmp_path / "missing.db3")]) == 2
    assert "missing.db3: recording not found" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "hrc-cell/camera-to-robot"}')
    assert hrc_cell(["camera", "track", str(rec), "--extrinsics", str(bad)]) == 2
    assert "bad.json: version: missing" in capsys.readouterr().err
    assert hrc_cell(["camera", "record", str(tmp_path / "x.db3"), "--seconds", "0.1"]) == 2
    assert "no device connected" in capsys.readouterr().err
    assert hrc_cell(["camera", "info", str(tmp_path / "missing.bag")]) == 2
