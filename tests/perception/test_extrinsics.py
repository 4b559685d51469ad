"""The camera-to-robot transform file: round trip, and a clear error for every kind of bad file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from drivers.perception.extrinsics import (
    CalibrationResiduals,
    CameraExtrinsics,
    CameraIntrinsics,
    ExtrinsicsError,
)

INTR = CameraIntrinsics(
    640, 480, 615.5, 616.25, 321.0, 239.5, "brown_conrady", (0.1, -0.2, 0, 0, 0.01)
)


def _rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def _good(tmp_path: Path) -> tuple[CameraExtrinsics, Path]:
    ext = CameraExtrinsics.from_rotation_translation(
        _rot_z(30.0),
        [0.5, -0.2, 1.4],
        INTR,
        serial="923322071234",
        method="tsai",
        date="2025-02-03T10:11:12+00:00",
        residuals=CalibrationResiduals(1.5, 0.2),
        n_samples=17,
    )
    return ext, ext.save(tmp_path / "cam.json")


def test_round_trip_and_transform(tmp_path: Path) -> None:
    ext, path = _good(tmp_path)
    back = CameraExtrinsics.load(path)
    assert np.allclose(back.T_base_camera, ext.T_base_camera, atol=0, rtol=0)
    assert back.intrinsics == INTR
    assert back.serial == "923322071234" and back.n_samples == 17 and back.method == "tsai"
    assert back.residuals == CalibrationResiduals(1.5, 0.2)
    p_cam = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.1, 0.2, 2.0]])
    p_base = back.camera_to_base(p_cam)
    assert np.allclose(p_base[0], [0.5, -0.2, 1.4])
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    assert np.allclose(p_base[1], [0.5 + c, -0.2 + s, 1.4])
    assert np.allclose(back.base_to_camera(p_base), p_cam)
    data = json.loads(path.read_text())
    assert data["format"] == "hrc-cell/camera-to-robot" and data["version"] == 1
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temporary behind


def _mutated(tmp_path: Path, mutate) -> Path:
    _, path = _good(tmp_path)
    data = json.loads(path.read_text())
    mutate(data)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    return bad


def _set(path: list, value):
    def m(d):
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value

    return m


def _delete(path: list):
    def m(d):
        for k in path[:-1]:
            d = d[k]
        del d[path[-1]]

    return m


@pytest.mark.parametrize(
    "mutate, field, words",
    [
        (_set(["T_base_camera"], [[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "T_base_camera", "4 rows"),
        (_set(["T_base_camera", 1], [0, 1, 0]), "T_base_camera[1]", "row of 4"),
        (_set(["T_base_camera", 0, 0], 2.0), "T_base_camera", "orthonormal"),
        (
            _set(["T_base_camera"], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]),
            "T_base_camera",
            "det",
        ),
        (_set(["T_base_camera", 3], [0, 0, 1, 1]), "T_base_camera[3]", "[0, 0, 0, 1]"),
        (_set(["T_base_camera", 0, 3], "0.5"), "T_base_camera[0][3]", "number"),
        (_delete(["T_base_camera"]), "T_base_camera", "missing"),
        (_delete(["camera", "intrinsics", "fx"]), "camera.intrinsics.fx", "missing"),
        (_set(["camera", "intrinsics", "width"], 640.5), "camera.intrinsics.width", "integer"),
        (_set(["camera", "intrinsics", "fy"], -3), "camera.intrinsics.fy", "> 0"),
        (_set(["camera", "intrinsics", "coeffs"], [0, 0, 0]), "camera.intrinsics.coeffs", "5"),
        (_set(["camera", "serial"], 1234), "camera.serial", "string"),
        (_set(["setup"], "eye-on-hand"), "setup", "eye-to-hand"),
        (_set(["format"], "something"), "format", "hrc-cell/camera-to-robot"),
        (_set(["version"], 2), "version", "unsupported"),
        (_set(["date"], "yesterday"), "date", "ISO-8601"),
        (_set(["residuals", "translation_mm"], None), "residuals.translation_mm", "number"),
        (_delete(["residuals", "rotation_deg"]), "residuals.rotation_deg", "missing"),
        (_set(["n_samples"], True), "n_samples", "integer"),
        (_set(["resduals"], {}), "resduals", "unknown key"),
    ],
)
def test_bad_field_names_file_and_field(tmp_path: Path, mutate, field: str, words: str) -> None:
    bad = _mutated(tmp_path, mutate)
    with pytest.raises(ExtrinsicsError) as ei:
        CameraExtrinsics.load(bad)
    msg = str(ei.value)
    assert str(bad) in msg and f": {field}:" in msg and words in msg, msg
    assert ei.value.key == field


def test_bad_json_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "trunc.json"
    _, good = _good(tmp_path)
    bad.write_text(good.read_text()[:50])
    with pytest.raises(ExtrinsicsError, match=r"trunc\.json: <json>: not valid JSON \(line"):
        CameraExtrinsics.load(bad)
    with pytest.raises(ExtrinsicsError, match=r"nope\.json: <file>: no such file"):
        CameraExtrinsics.load(tmp_path / "nope.json")
    top = tmp_path / "list.json"
    top.write_text("[1, 2]")
    with pytest.raises(ExtrinsicsError, match="<top level>: expected an object"):
        CameraExtrinsics.load(top)


def test_rounded_hand_written_rotation_is_accepted(tmp_path: Path) -> None:
    R = np.round(_rot_z(45.0), 4)  # what someone typing numbers would write
    ext = CameraExtrinsics.from_rotation_translation(R, [0, 0, 1], INTR)
    back = CameraExtrinsics.load(ext.save(tmp_path / "hand.json"))
    assert np.allclose(back.rotation, R)


def test_invalid_object_is_not_written(tmp_path: Path) -> None:
    T = np.eye(4)
    T[0, 0] = 3.0
    with pytest.raises(ExtrinsicsError, match="orthonormal"):
        CameraExtrinsics(T_base_camera=T, intrinsics=INTR)
    ext, path = _good(tmp_path)
    ext.method = ""
    with pytest.raises(ExtrinsicsError, match="method"):
        ext.save(path)
    assert CameraExtrinsics.load(path).method == "tsai"  # the previous good file is intact
