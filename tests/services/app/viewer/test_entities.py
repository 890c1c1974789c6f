"""What the viewer logs for each message, read back from the .rrd it wrote (no Zenoh here)."""

from __future__ import annotations

import numpy as np
import pytest
from planner_rooms import room_grid, room_layout, scene_state
from rrd_rows import latest, rrd_rows

from common.geometry import camera_pose, yaw_to_quat
from common.messages import (
    Interest,
    NavGoal,
    NavStatus,
    ObjectState,
    PlacedObject,
    Recomposition,
    RGBDFrame,
    RobotPose,
    ScanDone,
    ViewCandidate,
    ViewDone,
)
from common.obb import OBB
from services.app.viewer import entities
from services.app.viewer.entities import LogConfig, SceneLogger, decimate, heat_colours, instance_colour
from services.app.viewer.sinks import Outputs, close_recording, open_recording
from services.recorder.exports import category_colour

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _frame(pose: np.ndarray) -> RGBDFrame:
    colour = np.zeros((480, 640, 3), np.uint8)
    colour[:, :320] = (200, 30, 30)
    return RGBDFrame(K=K, T_world_cam=pose, color=colour, depth=np.full((480, 640), 1500, np.uint16))


def _placed(catalog, object_id: int, category: str, centre, yaw: float, scale=(1.0, 1.0, 1.0)) -> PlacedObject:
    model = catalog.of_category(category)[0]
    box = OBB.from_yaw(centre, yaw, np.asarray(model.extents) * scale)
    return PlacedObject(id=object_id, category=category, cad_id=model.id, translation=box.center,
                        rotation=yaw_to_quat(yaw), scale=np.asarray(scale, dtype=float), obb=box, score=0.8)


def _logged(tmp_path, messages, **config):
    """Log ``messages`` with a SceneLogger into an .rrd and read its rows back."""
    path = tmp_path / "scan.rrd"
    recording, _ = open_recording(Outputs(save=path), "test")
    logger = SceneLogger(recording, LogConfig(**config))
    for msg in messages:
        logger.log(msg)
    close_recording(recording)
    return rrd_rows(path)


def test_decimate_keeps_evenly_strided_rows():
    points = np.arange(30, dtype=np.float32).reshape(10, 3)
    np.testing.assert_array_equal(decimate(points, 4), points[[0, 2, 5, 7]])  # floor(i * 10 / 4)
    assert decimate(points, 10) is points and decimate(points[:0], 3).shape == (0, 3)
    with pytest.raises(ValueError, match="max_points"):
        decimate(points, 0)


def test_colours_of_instances_heat_and_cells():
    assert len({tuple(instance_colour(i)) for i in range(50)}) == 50
    np.testing.assert_array_equal(heat_colours(np.array([0.0, 2.0])), [[0, 0, 255], [255, 0, 0]])
    np.testing.assert_array_equal(heat_colours(np.array([0.5, 0.5])), [[255, 0, 0], [255, 0, 0]])
    grid = room_grid(1.0, 1.0)
    grid.cells[:] = 0
    grid.cells[0, :3] = (0, 1, 2)
    np.testing.assert_array_equal(entities.occupancy_values(grid)[0, :3], [255, 0, 100])


def test_a_frame_is_the_camera_at_its_pose_with_its_images_downscaled(tmp_path):
    pose = camera_pose(np.array([1.0, 2.0, 1.25]), 0.4, 0.3)
    frame = _frame(pose)
    rows = _logged(tmp_path, [NavGoal(iteration=3, path=np.zeros((0, 2))), frame], frame_downscale=2, catalog=str(tmp_path))
    camera = "/" + entities.CAMERA
    np.testing.assert_allclose(latest(rows, camera, "Transform3D:translation"), [[1.0, 2.0, 1.25]])
    np.testing.assert_allclose(np.reshape(latest(rows, camera, "Transform3D:mat3x3"), (3, 3), order="F"), pose[:3, :3],
                               atol=1e-6)
    np.testing.assert_allclose(np.reshape(latest(rows, camera, "Pinhole:image_from_camera"), (3, 3), order="F"),
                               [[300, 0, 160], [0, 300, 120], [0, 0, 1]])
    np.testing.assert_allclose(latest(rows, camera, "Pinhole:resolution"), [[320, 240]])
    assert latest(rows, camera, "iteration") == 3  # the frame belongs to the goal it was taken for
    assert latest(rows, "/" + entities.COLOUR, "EncodedImage:media_type") == ["image/jpeg"]
    depth_format = latest(rows, "/" + entities.DEPTH, "DepthImage:format")[0]
    assert (depth_format["width"], depth_format["height"]) == (320, 240)
    assert latest(rows, "/" + entities.DEPTH, "DepthImage:meter") == [pytest.approx(1000.0)]


def test_clouds_are_decimated_logged_when_their_version_changes_and_cleared_when_gone(tmp_path):
    cloud = np.random.default_rng(0).uniform(0.0, 2.0, (5000, 3)).astype(np.float32)
    grid, layout = room_grid(4.0, 3.0), room_layout(4.0, 3.0)
    first = ObjectState(id=7, points=cloud, version=1)
    other = ObjectState(id=9, points=cloud[:100], version=1)
    states = [scene_state(0, grid, layout, [first, other], RobotPose()),
              scene_state(1, grid, layout, [first, other], RobotPose()),  # unchanged: not logged again
              scene_state(2, grid, layout, [ObjectState(id=7, points=cloud[:3000], version=2)], RobotPose())]
    rows = _logged(tmp_path, states, max_cloud_points=2000, catalog=str(tmp_path))
    seven = [row for row in rows["/world/scene/objects/7"] if row.get("Points3D:positions") is not None]
    assert [row["iteration"] for row in seven] == [0, 2]
    assert [len(row["Points3D:positions"]) for row in seven] == [2000, 2000]
    np.testing.assert_allclose(seven[0]["Points3D:positions"][1], cloud[2], rtol=1e-6)  # floor(1 * 5000 / 2000)
    assert seven[0]["Points3D:colors"] == [int.from_bytes(bytes([*instance_colour(7), 255]), "big")]
    nine = rows["/world/scene/objects/9"]
    assert len(nine[0]["Points3D:positions"]) == 100 and nine[-1]["Clear:is_recursive"] == [True]
    occupancy = latest(rows, "/" + entities.OCCUPANCY, "GridMap:translation")
    np.testing.assert_allclose(occupancy, [[*grid.origin, -entities.OCCUPANCY_BELOW_FLOOR_M]], atol=1e-6)
    assert len(latest(rows, "/" + entities.WALLS, "LineStrips3D:strips")) == 4


def test_each_model_is_a_box_at_its_pose_in_its_categorys_colour_with_its_mesh(tmp_path, tiny_catalog):
    sofa = _placed(tiny_catalog, 1, "sofa", [2.0, 1.0, 0.4], 0.3, scale=(1.1, 1.0, 0.9))
    chair = _placed(tiny_catalog, 2, "chair", [0.5, 2.0, 0.45], -1.2)
    moved = _placed(tiny_catalog, 1, "sofa", [2.5, 1.0, 0.4], 0.3, scale=(1.1, 1.0, 0.9))
    rows = _logged(tmp_path, [Recomposition(iteration=0, layout=room_layout(4.0, 3.0), objects=[sofa, chair]),
                              Recomposition(iteration=1, layout=room_layout(4.0, 3.0), objects=[moved])],
                   catalog=str(tiny_catalog.root))
    first = rows["/world/recomposition/1"][0]
    np.testing.assert_allclose(first["Boxes3D:centers"], [sofa.translation], atol=1e-6)
    extents = np.asarray(tiny_catalog.get(sofa.cad_id).extents)
    np.testing.assert_allclose(first["Boxes3D:half_sizes"], [extents * sofa.scale / 2], rtol=1e-6)
    w, x, y, z = sofa.rotation
    np.testing.assert_allclose(first["Boxes3D:quaternions"], [[x, y, z, w]], atol=1e-6)
    assert first["Boxes3D:labels"] == ["sofa #1"]
    assert first["Boxes3D:colors"] == [int.from_bytes(bytes(category_colour("sofa")), "big")]
    np.testing.assert_allclose(latest(rows, "/world/recomposition/1", "Boxes3D:centers"), [moved.translation], atol=1e-6)
    model = rows["/world/recomposition/1/model"]
    assert sum(row.get("Mesh3D:vertex_positions") is not None for row in model) == 1  # the mesh is sent once
    np.testing.assert_allclose(latest(rows, "/world/recomposition/1/model", "Transform3D:translation"),
                               [moved.translation], atol=1e-6)
    np.testing.assert_allclose(latest(rows, "/world/recomposition/1/model", "Transform3D:scale"), [moved.scale], atol=1e-6)
    assert rows["/world/recomposition/2"][-1]["Clear:is_recursive"] == [True]  # not placed any more


def test_without_the_catalog_a_model_is_the_box_it_was_fitted_to(tmp_path, tiny_catalog):
    sofa = _placed(tiny_catalog, 1, "sofa", [2.0, 1.0, 0.4], 0.3)
    sofa.obb = OBB.from_yaw([2.1, 1.0, 0.4], 0.5, [1.8, 0.9, 0.8])
    rows = _logged(tmp_path, [Recomposition(iteration=0, objects=[sofa])], catalog=str(tmp_path / "no-catalog"))
    np.testing.assert_allclose(latest(rows, "/world/recomposition/1", "Boxes3D:centers"), [[2.1, 1.0, 0.4]], atol=1e-6)
    np.testing.assert_allclose(latest(rows, "/world/recomposition/1", "Boxes3D:half_sizes"), [[0.9, 0.45, 0.4]],
                               atol=1e-6)
    assert "/world/recomposition/1/model" not in rows


def test_interest_goal_and_the_path_driven(tmp_path):
    heat = np.array([0.1, 0.9, 0.5, 0.7], dtype=np.float32)
    voxels = np.arange(12, dtype=np.float32).reshape(4, 3)
    candidates = [ViewCandidate(target=RobotPose(1.0, 1.0, 0.0), heat=0.2, cost=1.0),
                  ViewCandidate(target=RobotPose(2.0, 1.0, np.pi / 2), heat=0.8, cost=2.0),
                  ViewCandidate(target=RobotPose(3.0, 1.0, 0.0), heat=0.5, cost=-1.0)]
    interest = Interest(iteration=2, heat_voxels=voxels, heat=heat, candidates=candidates, chosen=1,
                        frontier_points=np.zeros((5, 3), np.float32))
    goal = NavGoal(iteration=3, target=RobotPose(2.0, 1.0, np.pi / 2), camera_pitch=0.2,
                   path=np.array([[0.5, 0.5], [2.0, 1.0]]), reason="object")
    messages = [_frame(camera_pose(np.array([0.5, 0.5, 1.2]), 0.0, 0.2)), interest, goal,
                NavStatus(iteration=3, state="moving", pose=RobotPose(1.0, 0.7, 0.0)),
                NavStatus(iteration=3, state="moving", pose=RobotPose(1.005, 0.7, 0.0)),  # closer than path_step_m
                ViewDone(iteration=3, pose=RobotPose(2.0, 1.0, np.pi / 2),
                         T_world_cam=camera_pose(np.array([2.0, 1.0, 1.2]), np.pi / 2, 0.2)),
                ScanDone(iterations=4, reason="view budget spent")]
    rows = _logged(tmp_path, messages, max_heat_voxels=2, catalog=str(tmp_path))
    np.testing.assert_allclose(latest(rows, "/" + entities.HEAT, "Points3D:positions"), voxels[[1, 3]])  # the hottest
    assert len(latest(rows, "/world/planner/frontier_points", "Points3D:positions")) == 5
    arrows = latest(rows, "/" + entities.CANDIDATES, "Arrows3D:origins")
    np.testing.assert_allclose(np.asarray(arrows)[:, :2], [[1, 1], [2, 1], [3, 1]])
    grey = int.from_bytes(bytes([*entities.UNREACHABLE_COLOUR, 255]), "big")
    assert latest(rows, "/" + entities.CANDIDATES, "Arrows3D:colors")[2] == grey
    np.testing.assert_allclose(latest(rows, "/" + entities.CHOSEN, "Arrows3D:origins"), [[2, 1, entities.PATH_Z_M]])
    goal_pose = camera_pose(np.array([2.0, 1.0, 1.2]), np.pi / 2, 0.2)
    np.testing.assert_allclose(latest(rows, "/" + entities.GOAL, "Transform3D:translation"), [goal_pose[:3, 3]], atol=1e-6)
    np.testing.assert_allclose(np.reshape(latest(rows, "/" + entities.GOAL, "Transform3D:mat3x3"), (3, 3), order="F"),
                               goal_pose[:3, :3], atol=1e-6)
    np.testing.assert_allclose(latest(rows, "/" + entities.PLANNED_PATH, "LineStrips3D:strips")[0],
                               [[0.5, 0.5, entities.PATH_Z_M], [2.0, 1.0, entities.PATH_Z_M]])
    driven = np.asarray(latest(rows, "/" + entities.DRIVEN, "LineStrips3D:strips")[0])
    np.testing.assert_allclose(driven[:, :2], [[1.0, 0.7], [2.0, 1.0]])
    assert latest(rows, "/" + entities.VIEWS, "Points3D:labels") == ["view 3"]
    texts = [row["TextLog:text"][0] for row in rows["/" + entities.EVENTS] if row.get("TextLog:text")]
    assert texts[0].startswith("goal 3: object") and texts[-1] == "scan done after 4 views: view budget spent"
