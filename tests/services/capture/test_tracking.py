"""RGB-D tracking of a recording without poses: the world from the floor, levelling on the floor,
frames of a rendered walk tracked against the truth, and a tracked recording in the file camera."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from common.geometry import camera_heading, camera_pose, yaw_to_quat
from common.scene_spec import RobotStart, SceneSpec, SpecObject
from services.capture.file_camera import FileCamera, FileCameraConfig
from services.capture.recordings import RecordedFrame, RecordingError
from services.capture.recordings.tracking import (
    RGBDTracker,
    TrackingConfig,
    floor_in_camera,
    level,
    level_on_floor,
    normal_map,
    vertex_map,
    world_from_floor,
)
from services.capture.recordings.trajectory import read_tum
from sim.camera import CameraConfig
from sim.simulator import SimConfig, Simulator

SMALL = CameraConfig().resized(320, 240)


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1.0, 1.0)))


def test_the_world_from_the_floor_puts_the_camera_at_its_height_and_tilt():
    for yaw in (0.0, 0.7):
        truth = camera_pose(np.array([2.0, -1.0, 1.3]), yaw, math.radians(15))
        normal = truth[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the floor's up in camera coordinates
        found = world_from_floor(normal, 1.3)
        # the world's origin is under the camera and +x its heading: the same camera, at yaw 0
        np.testing.assert_allclose(found, camera_pose(np.array([0.0, 0.0, 1.3]), 0.0, math.radians(15)), atol=1e-12)


def test_levelling_on_the_floor_takes_out_tilt_and_height_errors():
    truth = camera_pose(np.array([1.0, 2.0, 1.3]), 0.4, math.radians(20))
    tilt = np.eye(4)
    tilt[:3, :3] = trimesh.transformations.rotation_matrix(math.radians(3), truth[:3, 0])[:3, :3]
    drifted = tilt @ truth
    drifted[:3, 3] = truth[:3, 3] + [0.0, 0.0, 0.04]
    to_drifted = drifted @ np.linalg.inv(truth)  # where the true floor (z = 0) lies in the drifted world
    normal = to_drifted[:3, :3] @ np.array([0.0, 0.0, 1.0])
    offset = -normal @ to_drifted[:3, 3]
    np.testing.assert_allclose(level_on_floor(drifted, normal, offset), truth, atol=1e-9)


def test_the_floor_is_the_lowest_large_level_plane_in_view():
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(1, 4, 3000), rng.uniform(-1.5, 1.5, 3000), np.zeros(3000)])
    table = np.column_stack([rng.uniform(1.5, 2.5, 1500), rng.uniform(-0.5, 0.5, 1500), np.full(1500, 0.75)])
    wall = np.column_stack([np.full(1500, 4.0), rng.uniform(-1.5, 1.5, 1500), rng.uniform(0, 2.5, 1500)])
    T = camera_pose(np.array([0.0, 0.0, 1.3]), 0.0, math.radians(25))
    world = np.vstack([table, wall, floor])
    points = (world - T[:3, 3]) @ T[:3, :3]  # world -> camera
    normal, height = floor_in_camera(points, TrackingConfig(), rng)
    assert height == pytest.approx(1.3, abs=0.01)
    np.testing.assert_allclose(normal, T[:3, :3].T @ [0.0, 0.0, 1.0], atol=0.01)
    assert floor_in_camera(points[len(table) + len(wall):][:0], TrackingConfig(), rng) is None


def test_normals_of_a_plane_face_the_camera():
    frame = RecordedFrame(color=np.zeros((24, 32, 3), np.uint8), depth=np.full((24, 32), 2000, np.uint16),
                          depth_scale=0.001, K=np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]]), timestamp_s=0.0)
    normals = normal_map(vertex_map(frame, 4.0), step_px=2)
    np.testing.assert_allclose(normals[2:-2, 2:-2], np.broadcast_to([0.0, 0.0, -1.0], (20, 28, 3)), atol=1e-9)
    assert not normals[:2].any() and not normals[:, -2:].any()


def test_level_keeps_position_heading_and_tilt():
    rolled = camera_pose(np.array([1.0, 2.0, 1.1]), 0.3, 0.2)
    rolled[:3, :3] = rolled[:3, :3] @ trimesh.transformations.rotation_matrix(0.05, [0, 0, 1])[:3, :3]
    out = level(rolled, 1.3)
    assert out[2, 3] == 1.3 and out[:2, 3] == pytest.approx([1.0, 2.0])
    assert camera_heading(out) == pytest.approx(camera_heading(rolled), abs=1e-9)
    assert abs(out[2, 0]) < 1e-12  # the camera's x axis lies level: no roll


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> SceneSpec:
    """A 5 x 4 m room with a table, a cabinet and a box: enough structure for every direction."""
    folder = tmp_path_factory.mktemp("room")
    objects = []
    for name, size, (x, y), yaw in [("table", (1.2, 0.8, 0.75), (1.0, 0.8), 0.3),
                                    ("cabinet", (0.5, 1.0, 1.6), (-1.8, -1.0), 0.0),
                                    ("box", (0.5, 0.5, 0.5), (1.5, -1.2), 0.8)]:
        path = folder / f"{name}.obj"
        trimesh.creation.box(extents=size).export(path)
        objects.append(SpecObject(id=name, category="table", translation=np.array([x, y, size[2] / 2]),
                                  rotation=yaw_to_quat(yaw), mesh=str(path)))
    return SceneSpec(name="tracked", floor=np.array([[-2.5, -2.0], [2.5, -2.0], [2.5, 2.0], [-2.5, 2.0]]),
                     objects=objects, robot_start=RobotStart(-1.0, 0.5, 0.0))


def _walk() -> list[np.ndarray]:
    """A camera 1.3 m up, tilted 20° down, driving 1 m while turning 40°, then turning back 30°
    and tilting to 30°: 5 cm and 2° a frame at most."""
    poses = [camera_pose(np.array([-1.0 + 0.05 * i, 0.5 - 0.02 * i, 1.3]), math.radians(-2 * i), math.radians(20))
             for i in range(21)]
    poses += [camera_pose(poses[-1][:3, 3], math.radians(-40 + 2 * i), math.radians(20 + 0.7 * i))
              for i in range(1, 16)]
    return poses


@pytest.fixture(scope="module")
def walk(room) -> tuple[list[RecordedFrame], list[np.ndarray]]:
    """The walk's frames, rendered with depth noise, and their true poses."""
    with Simulator(room, None, SimConfig(renderer="raycast", camera=SMALL)) as simulator:
        truth = _walk()
        frames = []
        for index, pose in enumerate(truth):
            view, depth = simulator.render_rgbd(pose)
            frames.append(RecordedFrame(color=view.color, depth=depth, depth_scale=simulator.config.depth_scale,
                                        K=simulator.K, timestamp_s=index / 30))
    return frames, truth


@pytest.mark.parametrize("motion", ["rigid", "level"])
def test_a_rendered_walk_is_tracked_within_centimetres(walk, motion):
    frames, truth = walk
    tracker = RGBDTracker(TrackingConfig(motion=motion))
    poses = [tracker.track(frame) for frame in frames]
    assert all(pose is not None for pose in poses) and tracker.counts["lost"] == 0
    assert poses[0][2, 3] == pytest.approx(1.3, abs=0.01)  # the floor fixed the height...
    assert camera_heading(poses[0])[1] == pytest.approx(math.radians(20), abs=math.radians(0.5))  # ...and the tilt
    align = truth[0] @ np.linalg.inv(poses[0])  # the first view aligned, as scan-file scores it
    errors = [np.linalg.norm((align @ pose)[:3, 3] - true[:3, 3]) for pose, true in zip(poses, truth, strict=True)]
    turns = [_rotation_deg(align @ pose, true) for pose, true in zip(poses, truth, strict=True)]
    assert max(errors) < 0.03 and max(turns) < 1.0, (max(errors), max(turns))


def test_tracking_waits_for_the_floor(walk):
    frames, _ = walk
    sky = RecordedFrame(color=frames[0].color, depth=np.zeros_like(frames[0].depth), depth_scale=0.001,
                        K=frames[0].K, timestamp_s=0.0)
    tracker = RGBDTracker()
    assert tracker.track(sky) is None and not tracker.started and tracker.counts["before_floor"] == 1
    assert tracker.track(frames[0]) is not None and tracker.started


def test_a_recording_without_odometry_is_tracked_by_the_file_camera(walk, tmp_path):
    from services.capture.realsense import write_realsense_recording

    frames, truth = walk
    recording = tmp_path / "walk.db3"
    write_realsense_recording(recording, frames, fps=30)
    trajectory = tmp_path / "tracked.tum"
    camera = FileCamera(FileCameraConfig(recording=str(recording), view_translation_m=0.3,
                                         trajectory_out=str(trajectory)))
    views = []
    while not camera.exhausted:
        views.append(camera.frame())
    camera.close()
    assert len(views) >= 4 and camera.poseless_frames == 0
    tracked = read_tum(trajectory)
    assert len(tracked.times_s) == len(frames)
    align = truth[0] @ np.linalg.inv(tracked.poses[0])
    assert np.linalg.norm((align @ tracked.poses[-1])[:3, 3] - truth[-1][:3, 3]) < 0.03
    blank = tmp_path / "blank.db3"
    write_realsense_recording(blank, [RecordedFrame(color=f.color, depth=np.zeros_like(f.depth), depth_scale=0.001,
                                                    K=f.K, timestamp_s=f.timestamp_s) for f in frames[:3]], fps=30)
    with pytest.raises(RecordingError, match="view of the floor"):
        FileCamera(FileCameraConfig(recording=str(blank)))


def test_a_tracking_config_that_cannot_work_is_refused():
    with pytest.raises(ValueError, match="tracking.motion"):
        TrackingConfig(motion="flying")
    with pytest.raises(ValueError, match="one entry per round"):
        TrackingConfig(reach_m=(0.1, 0.05), iterations=(10,))
