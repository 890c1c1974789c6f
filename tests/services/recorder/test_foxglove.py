"""Our messages as Foxglove's: every channel's conversion checked against hand-known numbers."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from planner_rooms import room_grid, room_layout, scene_state

from common.geometry import camera_pose, make_pose, quat_to_matrix, yaw_matrix, yaw_to_quat
from common.messages import (
    FREE,
    OBSTACLE,
    UNKNOWN,
    LocalisationCorrection,
    NavGoal,
    ObjectState,
    PlacedObject,
    Recomposition,
    RGBDFrame,
    RobotPose,
    ScanDone,
    ViewDone,
)
from common.obb import OBB
from services.recorder import foxglove as fx

STAMP = 1_700_000_000.25
"""Every test message's header stamp, seconds."""


def _stamped(msg, seq: int = 0):
    msg.stamped("r1", "s1", seq)
    msg.header.stamp = STAMP
    return msg


def _frame(depth_mm: int = 1500, depth_scale: float = 0.001) -> RGBDFrame:
    color = np.zeros((48, 64, 3), np.uint8)
    color[:, :32] = (255, 0, 0)  # left half red, right half black
    K = np.array([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]])
    depth = np.full((48, 64), round(depth_mm * 0.001 / depth_scale), np.uint16)
    depth[0, 0] = 0
    frame = RGBDFrame(K=K, width=64, height=48, color=color, depth=depth, depth_scale=depth_scale,
                      T_world_cam=camera_pose(np.array([1.0, 2.0, 1.3]), 0.0, 0.0))
    return _stamped(frame, 7)


def _quat_xyzw(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w])


def test_timestamps_and_topics():
    stamp = fx.timestamp(1.5)
    assert (stamp.seconds, stamp.nanos) == (1, 500_000_000)
    assert fx.topic("r1", fx.COLOR) == "/foxglove/r1/camera/color"
    with pytest.raises(ValueError, match="finite seconds"):
        fx.timestamp(-1.0)
    with pytest.raises(ValueError, match="expected one of"):
        fx.topic("r1", "camera/infrared")
    with pytest.raises(ValueError, match="robot"):
        fx.topic("r 1", fx.COLOR)


def test_color_is_a_jpeg_of_the_frame():
    image = fx.color_image(_frame(), jpeg_quality=95)
    assert image.format == "jpeg" and image.frame_id == "camera"
    assert (image.timestamp.seconds, image.timestamp.nanos) == (1_700_000_000, 250_000_000)
    bgr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape == (48, 64, 3)
    assert np.abs(bgr[24, 8].astype(int) - (0, 0, 255)).max() < 10  # red, in OpenCV's BGR
    assert bgr[24, 56].max() < 10


def test_depth_is_16uc1_millimetres_whatever_the_scale():
    for depth_scale in (0.001, 0.0001):
        image = fx.depth_image(_frame(1500, depth_scale))
        assert (image.width, image.height, image.encoding, image.step) == (64, 48, "16UC1", 128)
        depth = np.frombuffer(image.data, "<u2").reshape(48, 64)
        assert depth[10, 10] == 1500 and depth[0, 0] == 0


def test_calibration_is_the_pinhole_k():
    calibration = fx.camera_calibration(_frame())
    assert (calibration.width, calibration.height, calibration.distortion_model) == (64, 48, "plumb_bob")
    assert list(calibration.K) == [50.0, 0.0, 32.0, 0.0, 50.0, 24.0, 0.0, 0.0, 1.0]
    assert list(calibration.P) == [50.0, 0.0, 32.0, 0.0, 0.0, 50.0, 24.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert list(calibration.D) == [0.0] * 5


def test_camera_and_odometry_transforms():
    camera = fx.camera_transform(_frame())
    assert (camera.parent_frame_id, camera.child_frame_id) == ("map", "camera")
    assert (camera.translation.x, camera.translation.y, camera.translation.z) == (1.0, 2.0, 1.3)
    # looking along +x: camera x (right) = world -y, camera y (down) = world -z, camera z = world +x
    assert np.allclose(_quat_xyzw(camera.rotation), [-0.5, 0.5, -0.5, 0.5])
    correction = LocalisationCorrection(T_map_odom=make_pose(yaw_matrix(math.pi / 2), np.array([0.5, -0.2, 0.0])))
    odom = fx.odom_transform(_stamped(correction))
    assert (odom.parent_frame_id, odom.child_frame_id) == ("map", "odom")
    assert (odom.translation.x, odom.translation.y, odom.translation.z) == (0.5, -0.2, 0.0)
    assert np.allclose(_quat_xyzw(odom.rotation), [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    with pytest.raises(ValueError, match="rigid"):
        fx.frame_transform(np.diag([2.0, 1.0, 1.0, 1.0]), "map", "camera", STAMP)
    with pytest.raises(ValueError, match="distinct"):
        fx.frame_transform(np.eye(4), "map", "map", STAMP)


def _objects(sizes: list[int]) -> list[ObjectState]:
    rng = np.random.default_rng(0)
    return [ObjectState(id=10 + i, points=rng.uniform(0.0, 3.0, (n, 3)).astype(np.float32))
            for i, n in enumerate(sizes)]


def test_object_cloud_is_coloured_by_instance():
    objects = _objects([3, 2])
    objects[0].points[0] = (1.0, 2.0, 0.5)
    state = _stamped(scene_state(0, room_grid(4.0, 3.0), room_layout(4.0, 3.0), objects, RobotPose()), 0)
    cloud = fx.object_cloud(state)
    assert cloud.point_stride == 20 and cloud.frame_id == "map"
    assert [(f.name, f.offset) for f in cloud.fields] == [("x", 0), ("y", 4), ("z", 8), ("red", 12), ("green", 13),
                                                          ("blue", 14), ("alpha", 15), ("instance", 16)]
    points = np.frombuffer(cloud.data, fx.CLOUD_POINT)
    assert len(points) == 5 and list(points["instance"]) == [10, 10, 10, 11, 11]
    assert (points["x"][0], points["y"][0], points["z"][0]) == (1.0, 2.0, 0.5)
    colours = np.stack([points["red"], points["green"], points["blue"]], -1)
    assert (colours[:3] == fx.instance_rgb([10])).all() and (colours[3:] == fx.instance_rgb([11])).all()
    assert not (colours[0] == colours[3]).all() and (points["alpha"] == 255).all()


def test_object_cloud_is_decimated_to_its_bound():
    state = _stamped(scene_state(0, room_grid(4.0, 3.0), room_layout(4.0, 3.0), _objects([150, 100]),
                        RobotPose()), 0)
    points = np.frombuffer(fx.object_cloud(state, max_points=100).data, fx.CLOUD_POINT)
    assert len(points) == 50 + 34  # every 3rd point of each (ceil(250 / 100) = 3)
    assert np.array_equal(points["x"][:50], state.objects[0].points[::3, 0])
    empty = _stamped(scene_state(0, room_grid(4.0, 3.0), room_layout(4.0, 3.0), [], RobotPose()), 0)
    assert fx.object_cloud(empty).data == b""
    with pytest.raises(ValueError, match="max_points"):
        fx.object_cloud(state, max_points=0)


def test_occupancy_grid_keeps_the_cells_and_their_place():
    grid = room_grid(4.0, 3.0, known=lambda xy: xy[:, 0] < 2.0)
    state = _stamped(scene_state(0, grid, room_layout(4.0, 3.0), [], RobotPose()), 0)
    message = fx.occupancy_grid(state)
    assert (message.column_count, message.cell_stride, message.row_stride) == (92, 5, 460)  # (4 + 0.6) / 0.05
    assert (message.cell_size.x, message.cell_size.y) == (0.05, 0.05)
    assert (message.pose.position.x, message.pose.position.y, message.pose.position.z) == (-0.3, -0.3, 0.0)
    cells = np.frombuffer(message.data, fx.GRID_CELL).reshape(72, 92)  # (3 + 0.6) / 0.05 rows
    assert np.array_equal(cells["occupancy"], grid.cells)
    assert {UNKNOWN, FREE, OBSTACLE} <= set(np.unique(grid.cells))
    assert (cells["alpha"][grid.cells == UNKNOWN] == 0).all()
    assert (cells["alpha"][grid.cells == OBSTACLE] == fx.GRID_RGBA[OBSTACLE][3]).all()


def _recomposition() -> Recomposition:
    box = OBB.from_yaw([1.0, 1.5, 0.4], 0.3, [1.8, 0.9, 0.8])
    placed = PlacedObject(id=1, category="sofa", cad_id="sofa_003", translation=box.center, rotation=yaw_to_quat(0.3),
                          obb=box, score=0.75)
    return _stamped(Recomposition(iteration=2, layout=room_layout(4.0, 3.0), objects=[placed]), 2)


def test_recomposition_replaces_the_scene_with_layout_and_boxes():
    update = fx.recomposition_scene(_recomposition())
    assert [d.type for d in update.deletions] == [SceneEntityDeletion.ALL]
    layout, sofa = update.entities
    assert layout.id == "layout" and len(layout.cubes) == 4 and len(layout.lines[0].points) == 4
    assert sorted(round(c.size.x, 6) for c in layout.cubes) == [3.0, 3.0, 4.0, 4.0]
    assert all(c.size.z == 2.5 and c.pose.position.z == 1.25 for c in layout.cubes)
    assert sofa.id == "object/1" and sofa.frame_id == "map"
    cube = sofa.cubes[0]
    assert (cube.size.x, cube.size.y, cube.size.z) == (1.8, 0.9, 0.8)
    assert (cube.pose.position.x, cube.pose.position.y, cube.pose.position.z) == (1.0, 1.5, 0.4)
    assert np.allclose(_quat_xyzw(cube.pose.orientation), [0.0, 0.0, math.sin(0.15), math.cos(0.15)])
    assert sofa.texts[0].text == "sofa 1" and sofa.texts[0].pose.position.z == pytest.approx(0.9)
    assert {kv.key: kv.value for kv in sofa.metadata} == {"category": "sofa", "cad_id": "sofa_003", "score": "0.75"}


def test_goals_and_views_are_arrows():
    goal = _stamped(NavGoal(iteration=3, target=RobotPose(2.0, 1.0, math.pi / 2), camera_pitch=0.2,
                   path=np.array([[0.5, 0.5], [1.0, 0.8], [2.0, 1.0]]), reason="object"), 3)
    (entity,) = fx.goal_scene(goal).entities
    assert entity.id == "goal/3" and len(entity.lines[0].points) == 3
    arrow = entity.arrows[0]
    assert (arrow.pose.position.x, arrow.pose.position.y) == (2.0, 1.0)
    assert np.allclose(_quat_xyzw(arrow.pose.orientation), [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    assert {kv.key: kv.value for kv in entity.metadata} == {"reason": "object", "camera_pitch_deg": "11.5"}
    T = camera_pose(np.array([1.0, 1.0, 1.2]), 0.7, 0.3)
    (view,) = fx.view_scene(_stamped(ViewDone(iteration=3, T_world_cam=T), 3)).entities
    arrow = view.arrows[0]
    assert view.id == "view/3"
    assert (arrow.pose.position.x, arrow.pose.position.y, arrow.pose.position.z) == (1.0, 1.0, 1.2)
    o = arrow.pose.orientation
    assert np.allclose(quat_to_matrix([o.w, o.x, o.y, o.z])[:, 0], T[:3, 2])  # the arrow along the optical axis


def test_each_message_type_draws_its_channels():
    config = fx.FoxgloveConfig()
    state = _stamped(scene_state(0, room_grid(4.0, 3.0), room_layout(4.0, 3.0), _objects([5]), RobotPose()), 0)
    drawn = {type(m).__name__: [t for t, _ in fx.foxglove_messages("r1", m, config)]
             for m in (_frame(), state, _recomposition(), _stamped(ScanDone()))}
    assert drawn == {"RGBDFrame": ["/foxglove/r1/camera/color", "/foxglove/r1/camera/depth",
                                   "/foxglove/r1/camera/calibration", "/foxglove/r1/tf"],
                     "SceneState": ["/foxglove/r1/objects/cloud", "/foxglove/r1/map/occupancy"],
                     "Recomposition": ["/foxglove/r1/recomposition"], "ScanDone": []}
    assert fx.foxglove_messages("r1", _frame(), fx.FoxgloveConfig(enabled=False)) == []
    strided = fx.FoxgloveConfig(frame_stride=3)
    assert [len(fx.foxglove_messages("r1", _stamped(_frame(), seq), strided)) for seq in range(7)] == [4, 0, 0, 4, 0,
                                                                                                      0, 4]


def test_config_is_checked():
    with pytest.raises(ValueError, match="jpeg_quality"):
        fx.FoxgloveConfig(jpeg_quality=0)
    with pytest.raises(ValueError, match="max_cloud_points"):
        fx.FoxgloveConfig(max_cloud_points=0)
    with pytest.raises(ValueError, match="frame_stride"):
        fx.FoxgloveConfig(frame_stride=0)
