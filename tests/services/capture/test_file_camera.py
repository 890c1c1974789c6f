"""Recordings as the camera: a session's frames read back, views picked by motion, poses from a
sidecar, a hand-held rig, the mount calibration, and the camera/base pairs that are refused."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from common import keys
from common.codec import encode
from common.geometry import camera_pose
from common.messages import RGBDFrame, RobotPose
from services.capture.backends import build_backend
from services.capture.file_camera import FileCamera, FileCameraConfig
from services.capture.recordings import RecordingError, open_recording
from services.capture.recordings.trajectory import write_tum
from services.capture.rig import CameraMount, HandHeld, Rig
from services.recorder.recording import McapRecording

K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])


def _frame(index: int, pose: np.ndarray) -> RGBDFrame:
    rng = np.random.default_rng(index)
    frame = RGBDFrame(K=K, width=32, height=24, T_world_cam=pose, T_odom_cam=pose, color=rng.integers(0, 256, (24, 32, 3), np.uint8),
                      depth=rng.integers(1, 4000, (24, 32), np.uint16), depth_scale=0.001)
    return frame.stamped("robot0", "scan0", index)


def _session(path, poses) -> list[RGBDFrame]:
    """A recorder's MCAP with one frame per pose, in small chunks (as a crash leaves them)."""
    recording = McapRecording(path, chunk_size=4096)
    frames = []
    for index, pose in enumerate(poses):
        frame = _frame(index, pose)
        frame.header.stamp = 100.0 + index / 30
        recording.write(keys.topic("robot0", keys.RGBD), frame, encode(frame))
        frames.append(frame)
    recording.close()
    return frames


def _walk(steps: int, step_m: float, turn_deg: float = 0.0) -> list[np.ndarray]:
    return [camera_pose(np.array([i * step_m, 0.0, 1.3]), math.radians(i * turn_deg), 0.2) for i in range(steps)]


def test_a_session_reads_back_exactly(tmp_path):
    written = _session(tmp_path / "recording.mcap", _walk(3, 0.5))
    read = list(open_recording(tmp_path / "recording.mcap").frames())
    assert len(read) == 3
    for frame, back in zip(written, read, strict=True):
        np.testing.assert_array_equal(back.color, frame.color)
        np.testing.assert_array_equal(back.depth, frame.depth)
        np.testing.assert_allclose(back.T_world_cam, frame.T_odom_cam)
        np.testing.assert_allclose(back.K, K)
        assert back.depth_scale == 0.001 and back.timestamp_s == pytest.approx(frame.header.stamp)


def test_a_session_in_segments_reads_every_frame_in_order(tmp_path):
    """A recorder restarted mid-scan wrote recording.1.mcap after recording.mcap: one session."""
    walk = _walk(5, 0.5)
    written = _session(tmp_path / "recording.mcap", walk[:2]) + _session(tmp_path / "recording.1.mcap", walk[2:])
    read = list(open_recording(tmp_path / "recording.mcap").frames())
    assert [back.T_world_cam[0, 3] for back in read] == pytest.approx([f.T_odom_cam[0, 3] for f in written])


def test_views_start_where_the_camera_moved_or_turned_enough(tmp_path):
    _session(tmp_path / "walk.mcap", _walk(10, 0.1))  # 0.0 .. 0.9 m along x
    camera = FileCamera(FileCameraConfig(recording=str(tmp_path / "walk.mcap"), view_translation_m=0.25))
    xs = []
    while not camera.exhausted:
        xs.append(camera.frame().T_world_cam[0, 3])
    np.testing.assert_allclose(xs, [0.0, 0.3, 0.6, 0.9], atol=1e-9)
    with pytest.raises(RecordingError, match="no more views"):
        camera.frame()
    camera.close()
    _session(tmp_path / "turn.mcap", _walk(7, 0.0, turn_deg=10))  # turning in place, 10° a frame
    turning = FileCamera(FileCameraConfig(recording=str(tmp_path / "turn.mcap"), view_rotation_deg=25))
    yaws = []
    while not turning.exhausted:
        pose = turning.frame().T_world_cam
        yaws.append(round(math.degrees(math.atan2(pose[1, 2], pose[0, 2]))))
    assert yaws == [0, 30, 60]


def test_a_sidecar_gives_the_poses_and_frames_outside_it_are_skipped(tmp_path):
    _session(tmp_path / "s.mcap", _walk(6, 0.0))  # the recording's own poses all stand still
    times = 100.0 + np.arange(2, 6) / 30  # the sidecar misses frames 0 and 1
    poses = np.array(_walk(4, 1.0))
    write_tum(tmp_path / "odom.tum", times, poses)
    camera = FileCamera(FileCameraConfig(recording=str(tmp_path / "s.mcap"), odometry=str(tmp_path / "odom.tum"),
                                         pose_tolerance_s=0.005))
    got = [camera.frame().T_world_cam for _ in range(4)]
    np.testing.assert_allclose(got, poses, atol=1e-8)
    assert camera.exhausted and camera.poseless_frames == 2 and camera.frames_read == 6
    with pytest.raises(RecordingError, match="in a row without a pose"):
        FileCamera(FileCameraConfig(recording=str(tmp_path / "s.mcap"), odometry=str(tmp_path / "odom.tum"),
                                    pose_tolerance_s=0.005, max_poseless_frames=2))


def test_recordings_that_cannot_play_are_clear_errors(tmp_path):
    (tmp_path / "cam.db3").write_bytes(b"not really")
    with pytest.raises(RecordingError, match="not a readable RealSense recording"):
        FileCamera(FileCameraConfig(recording=str(tmp_path / "cam.db3")))
    (tmp_path / "x.mcap").write_bytes(b"\x00" * 64)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        FileCamera(FileCameraConfig(recording=str(tmp_path / "x.mcap")))
    (tmp_path / "x.avi").write_bytes(b"\x00")
    with pytest.raises(RecordingError, match="unknown recording format"):
        open_recording(tmp_path / "x.avi")
    good = tmp_path / "good.mcap"
    _session(good, _walk(40, 0.5))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    camera = FileCamera(FileCameraConfig(recording=str(cut)))  # a crash-cut session plays up to its cut...
    views = 0
    while not camera.exhausted:
        camera.frame()
        views += 1
    assert 0 < views < 40


def test_a_hand_held_rig_follows_its_camera(tmp_path):
    _session(tmp_path / "walk.mcap", _walk(3, 1.0, turn_deg=90))
    rig = Rig(FileCamera(FileCameraConfig(recording=str(tmp_path / "walk.mcap"))), HandHeld(), None)
    for _ in range(3):
        rig.capture()
    assert rig.pose.x == pytest.approx(2.0) and rig.pose.yaw == pytest.approx(math.pi)
    assert rig.camera_pitch == pytest.approx(0.2) and rig.exhausted
    assert rig.odometry.distance_m == pytest.approx(2.0) and rig.odometry.motion_s == pytest.approx(2 / 30)
    np.testing.assert_allclose(rig.camera_pose, _walk(3, 1.0, turn_deg=90)[2])
    move = rig.move(np.array([[3.0, 0.0]]), None, None)
    assert not move.reached and "hand-held" in move.detail
    assert rig.move(np.zeros((0, 2)), None, None).reached
    rig.close()


def test_a_camera_without_poses_needs_a_base_with_odometry():
    live = SimpleNamespace(has_poses=False, exhausted=False, close=lambda: None)
    with pytest.raises(ValueError, match="carry no pose"):
        Rig(live, HandHeld(), None)
    with pytest.raises(ValueError, match="mount calibration"):
        Rig(live, SimpleNamespace(), None)


def test_the_mount_turns_the_base_pose_into_the_camera_pose(tmp_path):
    path = tmp_path / "mount.yaml"
    path.write_text("translation_m: [0.1, 0.0, 1.2]\ntilt_deg: 30\n")
    mount = CameraMount.load(path)
    assert mount.tilt == pytest.approx(math.radians(30))
    pose = mount.camera_pose(RobotPose(x=1.0, y=2.0, yaw=math.pi / 2))
    np.testing.assert_allclose(pose[:3, 3], [1.0, 2.1, 1.2], atol=1e-12)  # 0.1 m ahead of a base facing +y
    np.testing.assert_allclose(pose[:3, 2], [0.0, math.cos(math.radians(30)), -0.5], atol=1e-12)  # optical axis
    path.write_text(f"T_base_cam: {np.round(mount.T_base_cam, 12).tolist()}\n")
    np.testing.assert_allclose(CameraMount.load(path).T_base_cam, mount.T_base_cam, atol=1e-9)
    for bad in ("[1, 2]", "translation_m: [1, 2]", "T_base_cam: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "{"):
        path.write_text(bad)
        with pytest.raises(ValueError, match="mount"):
            CameraMount.load(path)


@pytest.mark.parametrize(("camera", "base", "what"), [("sim", "none", "simulator is camera and base"),
                                                      ("file", "sim", "simulator is camera and base"),
                                                      ("kinect", "none", "capture.camera"),
                                                      ("file", "wheels", "capture.base"),
                                                      ("ros2", "none", "needs the service's Zenoh session")])
def test_pairs_that_cannot_work_are_refused(camera, base, what):
    with pytest.raises(ValueError, match=what):
        build_backend(camera, base, SimpleNamespace())
