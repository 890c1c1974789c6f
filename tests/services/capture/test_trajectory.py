"""The TUM odometry sidecar: hand-computed poses, round trips, nearest-in-time lookup, bad files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.geometry import camera_pose
from services.capture.recordings import RecordingError
from services.capture.recordings.trajectory import read_tum, write_tum


def test_reads_a_hand_written_line(tmp_path):
    # a quarter turn about +z (qz = qw = sqrt(1/2)) at (1, 2, 3)
    path = tmp_path / "odom.txt"
    half = math.sqrt(0.5)
    path.write_text(f"# comment\n\n1.5 1 2 3 0 0 {half} {half}\n")
    trajectory = read_tum(path)
    np.testing.assert_allclose(trajectory.times_s, [1.5])
    np.testing.assert_allclose(trajectory.poses[0][:3, 3], [1, 2, 3])
    np.testing.assert_allclose(trajectory.poses[0][:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_round_trip_and_nearest_pose(tmp_path):
    times = np.array([0.0, 0.1, 0.2])
    poses = np.array([camera_pose(np.array([x, 0.5, 1.3]), yaw, 0.25) for x, yaw in [(0, 0), (1, 2), (2, -3)]])
    write_tum(tmp_path / "t.txt", times[::-1], poses[::-1])  # out of order on disk: read sorts by time
    trajectory = read_tum(tmp_path / "t.txt")
    np.testing.assert_allclose(trajectory.times_s, times)
    np.testing.assert_allclose(trajectory.poses, poses, atol=1e-8)
    np.testing.assert_allclose(trajectory.pose_at(0.13, 0.05), poses[1], atol=1e-8)
    assert trajectory.pose_at(0.35, 0.05) is None
    assert trajectory.pose_at(-0.2, 0.05) is None


@pytest.mark.parametrize(("text", "what"), [
    ("", "no poses"), ("1 2 3\n", "8 finite numbers"), ("1 0 0 0 0 0 0 nan\n", "8 finite numbers"),
    ("1 0 0 0 0 0 0 2\n", "norm"), ("a b c d e f g h\n", "expected 8 numbers"),
])
def test_malformed_files_name_the_problem(tmp_path, text, what):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(RecordingError, match=what):
        read_tum(path)
    with pytest.raises(RecordingError, match="no such"):
        read_tum(tmp_path / "missing.txt")


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=400))
def test_any_bytes_read_or_raise_recording_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "odom.txt"
    path.write_bytes(data)
    try:
        trajectory = read_tum(path)
    except RecordingError:
        return
    assert np.all(np.diff(trajectory.times_s) >= 0)
