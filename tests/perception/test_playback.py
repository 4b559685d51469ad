"""Playback of recordings through the real pyrealsense2, and its errors."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from drivers.realsense.camera import (
    CameraError,
    EndOfRecording,
    PlaybackCameraConfig,
    RealSenseCameraConfig,
    RecordingError,
    make_camera_from_config,
    playback,
)
from drivers.realsense.recording import inspect_recording
from sim_backends.synthetic_camera import (
    DEFAULT_T_BASE_CAMERA,
    FrameSpec,
    RecordingTruth,
    SceneRenderer,
)


def _read_all(path: Path | str) -> list:
    frames = []
    with playback(path) as cam:
        while True:
            try:
                frames.append(cam.read())
            except EndOfRecording:
                break
    return frames


def test_frame_by_frame_delivers_every_frame_in_order(short_clip: RecordingTruth) -> None:
    frames = _read_all(short_clip.path)
    described = [f.frame_number for f in short_clip.frames]
    numbers = [f.frame_number for f in frames if f.frame_number in described]
    dropped_n = [f.frame_number for f in short_clip.frames if f.dropped]
    assert numbers == [n for n in described if n not in dropped_n]  # all of them, in order
    assert len(dropped_n) == 1
    by_n = {f.frame_number: f for f in frames}
    after = dropped_n[0] + 1
    assert by_n[after].dropped_frames == 1  # the lost frame is reported with the next one
    assert all(by_n[n].dropped_frames == 0 for n in numbers if n != after)
    for f in frames:  # timestamps from 0, 30 fps
        assert f.t_s == pytest.approx(f.frame_number / 30.0, abs=1e-6)
        assert f.color.shape == (240, 320, 3) and f.depth.shape == (240, 320)
        assert f.depth_scale_m == pytest.approx(0.001)
    ci = short_clip.spec.color_intrinsics()
    got = frames[-1].intrinsics
    assert (got.width, got.height) == (ci.width, ci.height)
    assert np.allclose(
        [got.fx, got.fy, got.ppx, got.ppy], [ci.fx, ci.fy, ci.ppx, ci.ppy], atol=1e-3
    )


def test_colour_is_lossless_and_depth_is_aligned(short_clip: RecordingTruth) -> None:
    n = short_clip.frames[2].frame_number
    frames = {f.frame_number: f for f in _read_all(short_clip.path)}
    renderer = SceneRenderer(short_clip.spec, DEFAULT_T_BASE_CAMERA, seed=3)
    color, depth_in_depth_camera, truths = renderer.render(
        FrameSpec(people=tuple(_people(short_clip, n)))
    )
    f = frames[n]
    assert np.array_equal(f.color, color)
    # Under the person's chest (below the shoulder midpoint) the aligned depth is the person's,
    # far left of the image it is the wall's.
    tr = truths[0]
    u, v = tr.shoulders_px.mean(axis=0) + [0, 25]
    patch = f.depth_m()[int(v) - 3 : int(v) + 4, int(u) - 3 : int(u) + 4]
    assert np.median(patch[patch > 0]) == pytest.approx(tr.depth_m, rel=0.02)
    wall = f.depth_m()[int(v) - 3 : int(v) + 4, 5:12]
    assert np.median(wall[wall > 0]) == pytest.approx(4.0, rel=0.03)
    # The raw depth image is not on the colour grid (wider field of view, 15 mm aside): along
    # the chest row the person is fx_depth / fx_colour as wide there as in the aligned depth.
    di, ci = short_clip.spec.depth_intrinsics(), f.intrinsics
    v_raw = int(round((v - ci.ppy) * di.fy / ci.fy + di.ppy))
    width_aligned = (np.abs(f.depth_m()[int(v)] - tr.depth_m) < 0.1).sum()
    width_raw = (np.abs(depth_in_depth_camera[v_raw] * 0.001 - tr.depth_m) < 0.1).sum()
    assert width_raw / width_aligned == pytest.approx(di.fx / ci.fx, rel=0.1)


def _people(truth: RecordingTruth, n: int) -> list:
    from sim_backends.synthetic_camera import Person

    return [Person(tuple(p.torso_centre_base_m)) for p in truth.by_frame_number()[n].people]


def test_end_of_recording_is_explicit(short_clip: RecordingTruth) -> None:
    with playback(short_clip.path) as cam:
        n = 0
        with pytest.raises(EndOfRecording, match=r"after \d+ frames of 17 recorded"):
            while True:
                cam.read()
                n += 1
        assert 11 <= n <= 17  # 6 lead-in + 12 - 1 dropped; playback may lose lead-in frames
        with pytest.raises(EndOfRecording):
            cam.read()


def test_real_time_playback_never_blocks(short_clip: RecordingTruth, wait_until) -> None:
    """Real time: the playback goes on whether anyone reads or not, like a live camera (it
    never waits for its reader); a reader is handed the newest frame, never a queued one."""
    cam = make_camera_from_config(PlaybackCameraConfig(path=short_clip.path, real_time=True))
    with cam:
        # 8 frames that can be read (the first framesets of a playback are sometimes set aside:
        # incomplete, or colour paired with the depth of another instant)
        wait_until(lambda: cam.frames_arrived - cam.frames_set_aside >= 8, 30,
                   "frames played with nobody reading")
        assert cam.frames_delivered == 0  # nobody read, and the playback went on
        newest = cam.newest_frame_number
        first = cam.read_latest()
        # the newest (or one newer still, arrived since), never the first one queued: frame
        # numbers grow, and after 8 frames the newest is past the first few (at the start of a
        # playback a colour frame can come twice, so its number is not always 8)
        assert newest is not None and newest >= 4
        assert first is not None and first.frame_number >= newest
        assert cam.frames_delivered == 1
        seen = [first.frame_number]
        with pytest.raises(EndOfRecording):
            while True:
                seen.append(cam.read(timeout_s=2.0).frame_number)
        assert seen == sorted(set(seen))
        assert cam.frames_delivered == len(seen) < cam.frames_arrived  # the first: passed over


# --------------------------------------------------------------------------- bad files


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"nope\.db3: recording not found"):
        playback(tmp_path / "nope.db3").connect()


@pytest.mark.parametrize(
    "name, content, words",
    [
        ("empty.db3", b"", "empty file"),
        ("garbage.db3", b"hello world " * 100, "SQLite"),
        ("notes.txt", b"x", "unsupported recording type '.txt'"),
        ("fake.bag", b"this is not a bag", "not a ROS1 bag"),
    ],
)
def test_not_a_recording(tmp_path: Path, name: str, content: bytes, words: str) -> None:
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(RecordingError) as ei:
        playback(p).connect()
    assert str(p) in str(ei.value) and words in str(ei.value)


def test_truncated_recording(tmp_path: Path, short_clip: RecordingTruth) -> None:
    data = Path(short_clip.path).read_bytes()
    for frac in (0.5, 0.9):
        p = tmp_path / f"trunc{frac}.db3"
        p.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(RecordingError, match=r"corrupt or truncated \.db3 recording"):
            playback(p).connect()


def test_corrupt_frame_data_is_not_a_silent_short_recording(
    tmp_path: Path, short_clip: RecordingTruth
) -> None:
    # SQLite is intact but one colour image is garbage: pyrealsense2 silently stops playing
    # there; the camera notices that frames are missing and says so.
    p = tmp_path / "badframe.db3"
    shutil.copy(short_clip.path, p)
    con = sqlite3.connect(p)
    (tid,) = con.execute("SELECT id FROM topics WHERE name LIKE '%Color_0/image/data%'").fetchone()
    ids = [r[0] for r in con.execute(
        "SELECT id FROM messages WHERE topic_id = ? ORDER BY timestamp", (tid,))]  # fmt: skip
    con.execute("UPDATE messages SET data = zeroblob(64) WHERE id = ?", (ids[10],))
    con.commit()
    con.close()
    assert inspect_recording(p).n_color_frames == 17
    with playback(p) as cam:
        with pytest.raises(RecordingError, match=r"stopped after \d+ of 17 recorded frames"):
            for _ in range(20):
                cam.read()


# --------------------------------------------------------------------------- live camera


def test_live_camera_without_a_device_says_so() -> None:
    cam = make_camera_from_config(RealSenseCameraConfig(width=640, height=480, fps=30))
    with pytest.raises(CameraError, match="no device connected"):
        cam.connect()
    assert not cam.is_connected


def test_live_camera_config_errors() -> None:
    with pytest.raises(CameraError, match=r"camera.record_to: .*\.db3 files only"):
        make_camera_from_config(RealSenseCameraConfig(record_to="out.bag"))
    with pytest.raises(CameraError, match="camera.fps: expected an integer > 0"):
        make_camera_from_config(RealSenseCameraConfig(fps=0))
    with pytest.raises(RecordingError, match="camera.path: no recording file given"):
        make_camera_from_config(PlaybackCameraConfig())
    with pytest.raises(TypeError):
        make_camera_from_config("camera.db3")  # type: ignore[arg-type]


def test_reconnect_plays_from_the_start(short_clip: RecordingTruth) -> None:
    # The file holds 17 frames (6 lead-in). How many of the first ones a playback loses
    # varies with the machine's load (pyrealsense2's lead-in losses, seen 0-5), so the test
    # does not count them. What tells a restart from a resume: after 11 frames (all the file
    # minus its lead-in), the second connection goes back to a frame number at or before the
    # first connection's last one (a resume would go on after it), in order.
    cam = playback(short_clip.path)
    runs = []
    for n in (11, 4):
        with cam:
            runs.append([cam.read().frame_number for _ in range(n)])
            assert cam.frames_delivered == n
        assert not cam.is_connected
    for numbers in runs:
        assert numbers == sorted(set(numbers)), numbers
    assert runs[1][0] < runs[0][-1], runs
