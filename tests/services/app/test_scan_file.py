"""``recompose sim record`` and ``recompose scan-file`` end to end: a simulated scan written as a
real RealSense recording, played back through the whole stack, and recordings that cannot play."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from common.geometry import camera_heading, camera_pose
from common.scene_spec import RobotStart, SceneSpec, SpecObject
from services.app.scan import DemoConfig
from services.app.scan_file import ScanFileConfig, first_view_alignment, run_scan_file, write_truth_log
from services.app.sim_record import Sweep, interpolate, record_session, sweep_fractions
from services.capture.realsense import RealSensePlayback
from services.capture.recordings.session import SessionRecording
from services.capture.recordings.trajectory import Trajectory
from sim.trajectory_metrics import read_truth


@pytest.mark.slow  # two scans; `make test-all` runs it (CI keeps under 20 minutes with the unit tests of each part)
@pytest.mark.timeout(900)
def test_scan_file_of_a_recorded_scan_matches_the_demo(tiny_catalog, tmp_path):
    demo = DemoConfig(out=tmp_path / "demo", seed=5, max_views=4, renderer="raycast", catalog=tiny_catalog.root,
                      timeout_s=600)
    recorded = record_session(demo, tmp_path / "session.db3")
    # every frame of the scan, those taken on the way included, with the drifting odometry's poses
    assert recorded.frames > recorded.demo["views"] and recorded.odometry == tmp_path / "session.tum"
    assert recorded.truth == tmp_path / "session.truth.tum" and recorded.truth.exists()
    scanned = list(SessionRecording(tmp_path / "demo" / "recording.mcap").frames())
    played = list(RealSensePlayback(recorded.recording).frames())  # pyrealsense2's own playback
    assert len(played) == len(scanned) == recorded.frames
    for frame, back in zip(scanned, played, strict=True):
        np.testing.assert_array_equal(back.color, frame.color)
        assert np.abs(back.depth.astype(int) - frame.depth).max() <= 1
        np.testing.assert_allclose(back.K, frame.K, rtol=1e-6)
        assert back.depth_scale == frame.depth_scale
    report = run_scan_file(ScanFileConfig(recording=recorded.recording, odometry=recorded.odometry,
                                          scene=tmp_path / "demo" / "scene_spec.json", truth=recorded.truth,
                                          out=tmp_path / "file", catalog=tiny_catalog.root, timeout_s=600))
    assert report["done_reason"] == "the recording ended" and report["poses"] == "odometry"
    assert report["ATE_views"] > 0 and report["ATE_m"] < 0.1  # the truth scores the localised poses
    assert recorded.demo["views"] <= report["views"] <= recorded.frames  # frames 0.4 m apart: most are views
    for key in ("CA", "PA"):
        assert abs(report[key] - recorded.demo[key]) <= 0.1, (key, report[key], recorded.demo[key])
    for name in ("recomposition.json", "scene.glb", "topdown.png", "recording.mcap", "report.json"):
        assert (tmp_path / "file" / name).exists(), name


def _scan_file(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.app.cli", "scan-file", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd, env={**os.environ, "COLUMNS": "200"})


def test_recordings_that_cannot_play_fail_before_any_service_starts(tmp_path):
    (tmp_path / "odom.tum").write_text("0 0 0 0 0 0 0 1\n")
    (tmp_path / "foreign.db3").write_bytes(os.urandom(4096))
    foreign = _scan_file(str(tmp_path / "foreign.db3"), "--odometry", str(tmp_path / "odom.tum"),
                         "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert foreign.returncode == 1 and "not a readable RealSense recording" in foreign.stderr
    tracked = _scan_file(str(tmp_path / "foreign.db3"), "--out", str(tmp_path / "b"), cwd=tmp_path)  # tracked...
    assert tracked.returncode == 1 and "not a readable RealSense recording" in tracked.stderr  # ...once it opens
    (tmp_path / "cut.sens").write_bytes(b"\x04\x00\x00\x00" + b"\x00" * 20)
    cut = _scan_file(str(tmp_path / "cut.sens"), "--out", str(tmp_path / "c"), cwd=tmp_path)
    assert cut.returncode == 1 and "cut.sens" in cut.stderr
    assert not (tmp_path / "a" / "logs").exists()  # refused before any service started


def test_a_sweep_steps_evenly_between_the_scans_frames():
    poses = np.array([camera_pose(np.array([0.0, 0.0, 1.3]), 0.0, 0.26),
                      camera_pose(np.array([0.0, 0.0, 1.3]), np.radians(170.0), 0.87),  # a turn and a tilt
                      camera_pose(np.array([0.25, 0.0, 1.3]), np.radians(-170.0), 0.87)])  # on, the short way round
    fractions = sweep_fractions(poses, Sweep(step_m=0.1, step_deg=10.0))
    assert [i for i, _ in fractions] == [0] * 17 + [1] * 3 + [2]  # 170° in 10° steps; 0.25 m in 0.1 m steps
    swept = interpolate(poses, fractions)
    np.testing.assert_allclose(swept[[0, 17, -1]], poses, atol=1e-9)
    headings = np.degrees([camera_heading(pose) for pose in swept])
    assert np.abs(np.diff(headings[:18, 0])).max() <= 10.0 + 1e-9  # never more than a step
    assert np.allclose((np.diff(headings[17:20, 0]) + 180) % 360 - 180, 20.0 / 3)  # through 180°, not back round
    assert np.abs(swept[:, 2, 0]).max() < 1e-12  # the camera never rolls


def test_a_tracked_world_is_aligned_to_the_truth_at_the_first_view():
    yaw, shift = 0.6, np.array([2.0, -1.0])
    turn = np.eye(4)
    turn[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    turn[:2, 3] = shift
    times = np.arange(4) / 30
    tracked = np.array([camera_pose(np.array([0.3 * i, 0.1 * i, 1.3]), 0.2 * i, 0.26) for i in range(4)])
    truth = Trajectory(times_s=times, poses=np.array([turn @ pose for pose in tracked]))
    found_yaw, found_shift = first_view_alignment(Trajectory(times_s=times, poses=tracked), truth, 0.01)
    assert found_yaw == pytest.approx(yaw) and found_shift == pytest.approx(shift)


def test_the_scoring_truth_log_carries_the_truth_into_the_tracked_world(tmp_path):
    yaw, shift = -1.1, np.array([0.5, 3.0])
    turn = np.eye(4)
    turn[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    turn[:2, 3] = shift
    tracked = np.array([camera_pose(np.array([0.2 * i, 0.0, 1.3]), 0.1 * i, 0.3) for i in range(3)])
    truth = Trajectory(times_s=np.array([0.0, 1.0, 2.0]), poses=np.array([turn @ pose for pose in tracked]))
    assert write_truth_log(tmp_path / "truth.jsonl", Trajectory(times_s=np.array([0.0, 1.0, 5.0]), poses=tracked),
                           truth, 0.05, yaw, shift) == 2  # the last pose has no true one within 50 ms
    for (odometry, true), pose in zip(read_truth(tmp_path / "truth.jsonl"), tracked, strict=False):
        np.testing.assert_allclose(odometry, pose, atol=1e-12)
        np.testing.assert_allclose(true, pose, atol=1e-9)  # the truth, in the tracked world, is the tracked pose


def test_a_room_moved_by_a_turn_and_a_shift():
    spec = SceneSpec(name="r", floor=np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]),
                     objects=[SpecObject(id="a", category="chair", translation=np.array([1.0, 0.0, 0.4]),
                                         cad_id="chair-0")], robot_start=RobotStart(0.5, 0.5, 0.1))
    moved = spec.moved(np.pi / 2, np.array([10.0, 0.0]))
    np.testing.assert_allclose(moved.objects[0].translation, [10.0, 1.0, 0.4], atol=1e-12)
    np.testing.assert_allclose(moved.objects[0].rotation, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(moved.floor[1], [10.0, 2.0], atol=1e-12)
    assert (moved.robot_start.x, moved.robot_start.y, moved.robot_start.yaw) == pytest.approx((9.5, 0.5, 0.1 + np.pi / 2))
    back = moved.moved(-np.pi / 2, np.array([0.0, 10.0]))
    np.testing.assert_allclose(back.objects[0].translation, spec.objects[0].translation, atol=1e-12)
    np.testing.assert_allclose(back.floor, spec.floor, atol=1e-12)


@pytest.mark.slow  # a scan and a tracked replay; `make test-all` runs it
@pytest.mark.timeout(900)
def test_a_swept_recording_without_odometry_is_tracked_through_the_stack(tiny_catalog, tmp_path):
    demo = DemoConfig(out=tmp_path / "demo", seed=5, max_views=3, renderer="raycast", catalog=tiny_catalog.root,
                      timeout_s=600)
    recorded = record_session(demo, tmp_path / "sweep.db3", sweep=Sweep(step_m=0.1, step_deg=5.0))
    truth = read_truth(tmp_path / "demo" / "sim_truth.jsonl")
    assert recorded.frames > len(truth)  # the sweep renders between the scan's frames
    report = run_scan_file(ScanFileConfig(recording=recorded.recording, scene=tmp_path / "demo" / "scene_spec.json",
                                          truth=recorded.truth, out=tmp_path / "tracked", catalog=tiny_catalog.root,
                                          timeout_s=600))
    assert report["poses"] == "tracked" and report["done_reason"] == "the recording ended"
    assert (tmp_path / "tracked" / "tracked.tum").exists() and report["ATE_views"] > 0
    assert report["ATE_m"] < 0.1, report["ATE_m"]
