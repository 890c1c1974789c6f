"""Tests of sim/simulator.py: the habitat-style interface end to end on hand-made rooms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from common.messages import RGBDFrame, RobotPose
from sim.camera import CameraConfig, back_project
from sim.noise import DepthNoiseConfig
from sim.robot import robot_camera_pose
from sim.rooms import generate_room
from sim.segmentation import CONFUSABLE, SegmentationErrorConfig
from sim.simulator import SimConfig, Simulator

SMALL = CameraConfig().resized(160, 120)
# A 160x120 image has 1/16 of the pixels of 640x480, so the pixel threshold shrinks alike.
SMALL_SEGMENTER = dict(min_visible_px=300 // 16)
ROOM = [
    ("chair", "chair", "box", (0.5, 0.5, 0.9), (1.0, -0.6), 0.3),
    ("table", "table", "box", (1.2, 0.8, 0.75), (1.6, 0.5), -0.2),
    ("bin", "trash_bin", "cylinder", (0.35, 0.35, 0.5), (0.6, 0.3), 0.0),
]


def _config(renderer: str = "pybullet", noise: bool = True) -> SimConfig:
    return SimConfig(renderer=renderer, camera=SMALL, noise=DepthNoiseConfig(enabled=noise),
                     segmentation=SegmentationErrorConfig(**SMALL_SEGMENTER))


@pytest.mark.parametrize("renderer", ["pybullet", "raycast"])
def test_frame_has_what_an_rgbd_message_carries(mesh_scene, renderer):
    with Simulator(mesh_scene(ROOM, start=(-1.5, 0.0, 0.0)), None, _config(renderer)) as sim:
        frame = sim.render()
    assert frame.color.shape == (120, 160, 3) and frame.color.dtype == np.uint8
    assert frame.depth.shape == (120, 160) and frame.depth.dtype == np.uint16
    assert frame.instance_mask.dtype == np.int32
    assert {label.label for label in frame.labels} == set(np.unique(frame.instance_mask)) - {0}
    assert {label.category for label in frame.labels} <= {"chair", "sofa", "table", "desk", "trash_bin"}
    assert len(frame.labels) == 3
    message = RGBDFrame(K=frame.K, width=160, height=120, T_world_cam=frame.T_world_cam, color=frame.color,
                        depth=frame.depth, depth_scale=frame.depth_scale, instance_mask=frame.instance_mask,
                        labels=frame.labels)
    assert message.depth.max() > 0


def test_masked_pixels_back_project_onto_the_object_they_name(mesh_scene):
    spec = mesh_scene(ROOM, start=(-1.5, 0.0, 0.0))
    with Simulator(spec, None, _config(noise=False)) as sim:
        frame = sim.render()
        meshes = {obj.instance_id: obj.mesh for obj in sim.world.objects}
    points = back_project(frame.depth * frame.depth_scale, SMALL, frame.T_world_cam)
    for label in frame.labels:
        instance = frame.gt_label_instances[label.label]
        mask = (frame.instance_mask == label.label) & (frame.depth > 0)
        assert mask.sum() > 20
        _, distance, _ = trimesh.proximity.closest_point(meshes[instance], points[mask])
        assert distance.max() < 3e-3  # uint16 millimetres and pixel-centre rays
        assert np.all(frame.gt_instance_ids[mask] == instance)


def test_move_accumulates_odometry_and_moves_the_camera(mesh_scene):
    with Simulator(mesh_scene(ROOM, start=(-2.0, -2.0, 0.0)), None, _config()) as sim:
        result = sim.move(np.array([[-2.0, -2.0], [0.0, -2.0]]), final_yaw=math.pi / 2,
                          camera_pitch=math.radians(25))
        assert result.reached and result.distance_m == pytest.approx(2.0) and result.motion_s == pytest.approx(5.0)
        assert sim.camera_pose[:3, 3] == pytest.approx([0.0, -2.0, 1.3])
        assert sim.camera_pose[2, 2] == pytest.approx(-math.sin(math.radians(25)))
        onward = sim.move(np.array([[0.0, 0.0]]))  # already facing +y; clear of the chair and the bin
        assert onward.reached and onward.motion_s == pytest.approx(4.0)
        assert (sim.odometry.distance_m, sim.odometry.motion_s) == pytest.approx((4.0, 9.0))
        sim.reset(0)
        assert (sim.robot_pose.x, sim.robot_pose.y, sim.odometry.distance_m) == (-2.0, -2.0, 0.0)


def test_a_blocked_move_reports_failure_and_stops_short(mesh_scene):
    with Simulator(mesh_scene(ROOM, start=(-1.0, 0.3, 0.0)), None, _config()) as sim:
        result = sim.move(np.array([[2.5, 0.3]]))
        assert not result.reached and "bin" in result.detail
        # The bin (radius 0.175 m) stands at x = 0.6: the disc's centre stops 0.425 m short.
        assert sim.robot_pose.x == pytest.approx(0.6 - 0.175 - 0.25, abs=2e-3)


def test_reset_reseeds_noise_and_labels(mesh_scene):
    with Simulator(mesh_scene(ROOM, start=(-1.5, 0.0, 0.0)), None, _config("raycast")) as sim:
        first = sim.render()
        second = sim.render()
        sim.reset(0)
        again = sim.render()
    assert np.array_equal(first.depth, again.depth) and np.array_equal(first.instance_mask, again.instance_mask)
    assert not np.array_equal(first.depth, second.depth)
    assert {x.label for x in first.labels}.isdisjoint({x.label for x in second.labels})


def test_render_depth_ids_is_noiseless_ground_truth(mesh_scene):
    with Simulator(mesh_scene(ROOM, start=(-1.5, 0.0, 0.0)), None, _config()) as sim:
        view = sim.render_depth_ids(sim.camera_pose)
        frame = sim.render()
    assert view.color is None
    assert np.mean(view.instance_ids == frame.gt_instance_ids) > 0.98
    valid = frame.depth > 0
    error = np.abs(view.depth_m[valid] - frame.depth[valid] * frame.depth_scale)
    assert np.median(error) < 0.02


def test_a_start_inside_an_object_is_refused(mesh_scene):
    with pytest.raises(ValueError, match="robot_start"):
        Simulator(mesh_scene(ROOM, start=(1.6, 0.5, 0.0)), None, _config())


def test_unknown_renderer_is_refused():
    with pytest.raises(ValueError, match="renderer"):
        SimConfig(renderer="habitat")


def test_set_robot_pose_teleports_without_odometry(mesh_scene):
    with Simulator(mesh_scene(ROOM, start=(-1.5, 0.0, 0.0)), None, _config()) as sim:
        sim.set_robot_pose(RobotPose(x=-2.0, y=2.0, yaw=-math.pi / 2))
        assert sim.camera_pose[:3, 3] == pytest.approx([-2.0, 2.0, 1.3])
        assert sim.odometry.distance_m == 0.0
        with pytest.raises(ValueError, match="collides with table"):
            sim.set_robot_pose(RobotPose(x=1.6, y=0.5, yaw=0.0))
        view = sim.render_view(sim.camera_pose)
    assert view.color is not None and view.depth_m.shape == (120, 160)


def test_a_generated_room_renders_consistently(tiny_catalog):
    spec = generate_room(3, tiny_catalog)
    with Simulator(spec, tiny_catalog, _config(noise=False)) as sim:
        start = sim.robot_pose
        headings = [RobotPose(x=start.x, y=start.y, yaw=yaw) for yaw in np.arange(8) * math.pi / 4]
        sim.set_robot_pose(max(headings, key=lambda pose: np.count_nonzero(sim.render_depth_ids(
            robot_camera_pose(pose, sim.camera_pitch, sim.config.robot)).instance_ids)))
        frame = sim.render()
        raycast = sim.render_depth_ids(frame.T_world_cam)
        meshes = {obj.instance_id: obj.mesh for obj in sim.world.objects}
    assert np.mean(raycast.instance_ids == frame.gt_instance_ids) > 0.98
    assert frame.labels
    points = back_project(frame.depth * frame.depth_scale, SMALL, frame.T_world_cam)
    for label in frame.labels:
        instance = frame.gt_label_instances[label.label]
        truth = spec.objects[instance - 1].category
        assert label.category == truth or label.category in CONFUSABLE[truth]
        mask = (frame.instance_mask == label.label) & (frame.depth > 0)
        _, distance, _ = trimesh.proximity.closest_point(meshes[instance], points[mask])
        assert np.percentile(distance, 99) < 3e-3
