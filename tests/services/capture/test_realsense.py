"""services.capture.realsense without a camera: recordings written by pyrealsense2's own recorder
(rosbag2 .db3) and in librealsense's rosbag1 layout (.bag, tests/support/realsense_bag.py), played
back through pyrealsense2; broken files; the live camera with no device connected."""

from __future__ import annotations

import time

import numpy as np
import pyrealsense2 as rs
import pytest
from realsense_bag import write_realsense_bag

from services.capture.realsense import (
    RealSenseCamera,
    RealSenseConfig,
    RealSenseError,
    RealSensePlayback,
    write_realsense_recording,
)
from services.capture.recordings import RecordedFrame, RecordingError, open_recording


def synthetic_frames(count: int, width: int, height: int, depth_scale: float, seed: int = 0) -> list[RecordedFrame]:
    """``count`` frames of random colour and depth (zeros included), 30 fps from t = 12.5 s."""
    rng = np.random.default_rng(seed)
    K = np.array([[0.9 * width, 0.0, width / 2 - 0.5], [0.0, 0.95 * width, height / 2 - 0.5], [0.0, 0.0, 1.0]])
    frames = []
    for index in range(count):
        depth = rng.integers(0, 65536, (height, width), dtype=np.uint16)
        depth[rng.random((height, width)) < 0.1] = 0
        frames.append(RecordedFrame(color=rng.integers(0, 256, (height, width, 3), dtype=np.uint8), depth=depth,
                                    depth_scale=depth_scale, K=K, timestamp_s=12.5 + index / 30))
    return frames


def assert_played_back(written: list[RecordedFrame], played: list[RecordedFrame]) -> None:
    """Same frames in the same order: colour exact, depth within a unit, K, scale, timestamps."""
    assert len(played) == len(written)
    for sent, got in zip(written, played, strict=True):
        assert got.color.dtype == np.uint8 and got.depth.dtype == np.uint16
        np.testing.assert_array_equal(got.color, sent.color)
        assert np.abs(got.depth.astype(np.int64) - sent.depth).max() <= 1
        np.testing.assert_allclose(got.K, sent.K)
        assert got.depth_scale == sent.depth_scale  # the float32 option, read back as written
        assert abs(got.timestamp_s - sent.timestamp_s) < 1e-3
        assert got.T_world_cam is None
    assert np.all(np.diff([f.timestamp_s for f in played]) > 0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A small .db3 written by pyrealsense2's recorder, and its frames."""
    frames = synthetic_frames(6, 64, 48, 0.001, seed=1)
    path = tmp_path_factory.mktemp("realsense") / "small.db3"
    assert write_realsense_recording(path, frames) == len(frames)
    return path, frames


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("width", "height", "depth_scale", "count"), [(64, 48, 0.00025, 7), (640, 480, 0.001, 4)])
def test_db3_round_trip(tmp_path, width, height, depth_scale, count):
    frames = synthetic_frames(count, width, height, depth_scale)
    path = tmp_path / "scan.db3"
    write_realsense_recording(path, frames)
    playback = RealSensePlayback(path)
    assert playback.align is None  # written on the colour grid: depth comes back untouched
    assert_played_back(frames, list(playback.frames()))


@pytest.mark.timeout(60)
def test_open_recording_plays_a_db3(recording):
    path, frames = recording
    played = open_recording(path)
    assert isinstance(played, RealSensePlayback)
    assert_played_back(frames, list(played.frames()))


@pytest.mark.timeout(60)
def test_frames_reads_once_and_an_early_close_does_not_hang(recording):
    path, _ = recording
    playback = RealSensePlayback(path)
    frames = playback.frames()
    next(frames)
    frames.close()  # closes the playback with frames still queued
    with pytest.raises(RecordingError, match="once"):
        next(playback.frames())


@pytest.mark.timeout(60)
def test_camera_plays_a_recording_as_if_live(recording):
    path, frames = recording
    camera = RealSenseCamera(RealSenseConfig(playback=str(path), real_time=False))
    try:
        assert camera.has_poses is False
        camera.skip(2)
        played = []
        while not camera.exhausted:
            played.append(camera.frame())
        with pytest.raises(RecordingError, match="no more frames"):
            camera.frame()
    finally:
        camera.close()
    assert_played_back(frames[2:], played)


@pytest.mark.timeout(60)
def test_bag_round_trip_on_the_colour_grid(tmp_path):
    frames = synthetic_frames(5, 64, 48, 0.0005, seed=2)
    path = tmp_path / "viewer.bag"
    write_realsense_bag(path, frames)
    playback = RealSensePlayback(path)
    assert playback.align is None
    assert_played_back(frames, list(playback.frames()))


@pytest.mark.timeout(60)
def test_bag_depth_on_its_own_grid_is_aligned_to_colour(tmp_path):
    """Depth at half the colour resolution (same optical centre): rs.align brings it onto the colour
    grid, where a flat wall's constant depth covers every pixel."""
    frames = synthetic_frames(4, 64, 48, 0.001, seed=3)
    depth_K = np.array([[0.5 * frames[0].K[0, 0], 0.0, 15.5], [0.0, 0.5 * frames[0].K[1, 1], 11.5], [0.0, 0.0, 1.0]])
    walls = [np.full((24, 32), 1500 + 10 * index, dtype=np.uint16) for index in range(len(frames))]
    path = tmp_path / "viewer.bag"
    write_realsense_bag(path, frames, depth_K=depth_K, depth_size=(32, 24), depth_frames=walls)
    playback = RealSensePlayback(path)
    assert playback.align is not None
    played = list(playback.frames())
    assert len(played) == len(frames)
    for sent, wall, got in zip(frames, walls, played, strict=True):
        np.testing.assert_array_equal(got.color, sent.color)
        assert got.depth.shape == (48, 64)
        np.testing.assert_array_equal(got.depth, wall[0, 0])
        np.testing.assert_allclose(got.K, sent.K)
        assert abs(got.timestamp_s - sent.timestamp_s) < 1e-3


@pytest.mark.timeout(60)
@pytest.mark.parametrize("suffix", [".db3", ".bag"])
def test_truncated_recording_is_refused_quickly(tmp_path, recording, suffix):
    if suffix == ".db3":
        whole = recording[0].read_bytes()
    else:
        write_realsense_bag(tmp_path / "whole.bag", synthetic_frames(3, 64, 48, 0.001))
        whole = (tmp_path / "whole.bag").read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(whole[: len(whole) // 2])
    started = time.monotonic()
    with pytest.raises(RecordingError, match="not a readable RealSense recording"):
        list(RealSensePlayback(cut).frames())
    assert time.monotonic() - started < 10


@pytest.mark.timeout(60)
@pytest.mark.parametrize("suffix", [".db3", ".bag"])
@pytest.mark.parametrize("content", [b"", b"hello, not a recording\n", np.random.default_rng(4).bytes(4096)])
def test_foreign_file_is_refused(tmp_path, suffix, content):
    path = tmp_path / f"foreign{suffix}"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=str(path)):
        RealSensePlayback(path)


def test_missing_recording_is_refused(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        RealSensePlayback(tmp_path / "absent.db3")


def test_writer_refuses_what_the_recorder_cannot_write(tmp_path):
    frames = synthetic_frames(2, 64, 48, 0.001)
    with pytest.raises(ValueError, match=r"\.db3"):
        write_realsense_recording(tmp_path / "scan.bag", frames)
    with pytest.raises(ValueError, match="no frames"):
        write_realsense_recording(tmp_path / "scan.db3", [])
    mixed = [frames[0], synthetic_frames(1, 32, 24, 0.001)[0]]
    with pytest.raises(ValueError, match="frame 1: colour expected"):
        write_realsense_recording(tmp_path / "mixed.db3", mixed)
    assert not (tmp_path / "mixed.db3").exists()
    with pytest.raises(ValueError, match="does not increase"):
        write_realsense_recording(tmp_path / "still.db3", [frames[0], frames[0]])


@pytest.mark.timeout(60)
def test_live_camera_without_a_device_says_so():
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense device is connected")
    started = time.monotonic()
    with pytest.raises(RealSenseError, match="no RealSense device with serial '1234567890' is connected"):
        RealSenseCamera(RealSenseConfig(serial="1234567890"))
    with pytest.raises(RealSenseError, match="no RealSense device is connected"):
        RealSenseCamera(RealSenseConfig())
    assert time.monotonic() - started < 5
