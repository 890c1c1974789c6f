"""Frame-to-map registration on hand-made scenes: known odometry errors recovered, bad geometry and
registrations odometry cannot explain rejected, exact odometry kept exact, conflicting frames kept out of the map."""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest

from common.geometry import camera_pose, make_pose, yaw_matrix
from common.messages import RGBDFrame
from services.fusion.intake import IntakeConfig
from services.fusion.localisation import LocalisationConfig, Localiser, information_floor

WIDTH, HEIGHT = 160, 120
K = np.array([[120.0, 0, 80], [0, 120.0, 60], [0, 0, 1]])


def _scene(boxes):
    """A raycasting scene of axis-aligned boxes, each (min corner, size)."""
    scene = o3d.t.geometry.RaycastingScene()
    for corner, size in boxes:
        box = o3d.geometry.TriangleMesh.create_box(*size)
        box.translate(corner)
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    return scene


ROOM = [((-0.1, -0.1, -0.1), (5.2, 0.1, 2.6)), ((-0.1, 4.0, -0.1), (5.2, 0.1, 2.6)),  # walls along x
        ((-0.1, -0.1, -0.1), (0.1, 4.2, 2.6)), ((5.0, -0.1, -0.1), (0.1, 4.2, 2.6)),  # walls along y
        ((-0.1, -0.1, -0.1), (5.2, 4.2, 0.1)),  # floor
        ((3.0, 2.5, 0.0), (0.8, 0.6, 0.9)), ((1.0, 3.2, 0.0), (1.2, 0.5, 0.5))]  # a cabinet, a table
WALL = [((-5.0, 3.0, -5.0), (10.0, 0.1, 10.0))]  # one plane filling the view


def _frame(scene, T_true: np.ndarray, T_odom: np.ndarray) -> RGBDFrame:
    """The depth a camera at ``T_true`` sees (mm, pixel centres at integer coordinates, as fusion
    back-projects), labelled with the odometry pose ``T_odom``."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    directions = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1)
    world = directions.reshape(-1, 3) @ T_true[:3, :3].T  # z = 1 in the camera: t_hit is the depth
    rays = np.hstack([np.tile(T_true[:3, 3], (len(world), 1)), world]).astype(np.float32)
    depth = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(HEIGHT, WIDTH)
    depth_mm = np.where(np.isfinite(depth) & (depth < 5.0), np.round(depth * 1000), 0).astype(np.uint16)
    return RGBDFrame(K=K, width=WIDTH, height=HEIGHT, T_world_cam=T_odom, T_odom_cam=T_odom,
                     color=np.zeros((HEIGHT, WIDTH, 3), np.uint8), depth=depth_mm, depth_scale=0.001)


def _offset(T: np.ndarray, dx: float, dy: float, dyaw_deg: float) -> np.ndarray:
    """``T`` moved by a planar error about the world origin."""
    return make_pose(yaw_matrix(math.radians(dyaw_deg)), np.array([dx, dy, 0.0])) @ T


def _localiser(config: LocalisationConfig | None = None) -> Localiser:
    return Localiser(config or LocalisationConfig(), IntakeConfig(grid_columns=160))


def _seed_map(localiser: Localiser, scene, poses) -> None:
    for pose in poses:
        frame = _frame(scene, pose, pose)
        localiser.commit(frame, localiser.register(frame))


@pytest.mark.parametrize(("dx", "dy", "dyaw"), [(0.08, -0.04, 2.0), (-0.1, 0.05, -3.0), (0.0, 0.0, 0.0)])
def test_a_known_odometry_error_is_recovered(dx, dy, dyaw):
    scene = _scene(ROOM)
    localiser = _localiser()
    _seed_map(localiser, scene, [camera_pose(np.array([1.0, 1.0, 1.3]), math.radians(a), 0.3) for a in (20, 60)])
    true = camera_pose(np.array([2.0, 1.2, 1.3]), math.radians(45), 0.3)
    odom = _offset(true, dx, dy, dyaw)
    registration = localiser.register(_frame(scene, true, odom))
    assert registration.accepted, registration.reason
    error = np.linalg.inv(true) @ registration.T_map_cam
    # the odometry prior keeps a little of odometry's error: after 1 m driven its 4 cm (1σ) against
    # the registration's ~1.5 cm leaves about a tenth of it (11 mm of the first case's 9 cm)
    assert np.linalg.norm(error[:3, 3]) < max(0.002, 0.15 * math.hypot(dx, dy))
    assert math.degrees(math.acos(np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1))) < 0.5
    # the correction maps odometry onto the map: applied to the odometry pose it gives the truth
    localiser.commit(_frame(scene, true, odom), registration)
    np.testing.assert_allclose(localiser.T_map_odom @ odom, registration.T_map_cam, atol=1e-9)


def test_a_bare_wall_corrects_only_what_it_constrains():
    scene = _scene(WALL)  # the plane y = 3
    localiser = _localiser()
    seen = camera_pose(np.array([0.0, 0.0, 1.3]), math.pi / 2, 0.0)
    _seed_map(localiser, scene, [seen])
    odom = _offset(seen, 0.3, 0.05, 0.0)  # slid 0.3 m along the wall, 5 cm toward it
    registration = localiser.register(_frame(scene, seen, odom))
    assert registration.accepted, registration.reason
    # along the wall nothing in the view says where the camera is: odometry stays; toward it the
    # 5 cm are corrected as far as the prior allows (odometry's ~1.4 cm over 0.3 m against the
    # registration's ~1 cm: two thirds of the error go)
    np.testing.assert_allclose(registration.T_map_cam[:3, 3][[0, 2]], [0.3, 1.3], atol=0.005)
    assert abs(registration.T_map_cam[1, 3]) < 0.02


def test_a_view_that_constrains_nothing_is_rejected():
    localiser = _localiser()
    floor = _scene([((-50.0, -50.0, -0.1), (100.0, 100.0, 0.1))])  # planar motion: a floor pins none of x, y, yaw
    seen = camera_pose(np.array([0.0, 0.0, 1.3]), 0.0, 1.0)
    _seed_map(localiser, floor, [seen])
    registration = localiser.register(_frame(floor, seen, _offset(seen, 0.05, 0.0, 1.0)))
    assert not registration.accepted and "degenerate" in registration.reason


def test_a_registration_further_than_odometry_can_drift_is_rejected_and_kept_out_of_the_map():
    scene = _scene(ROOM)
    localiser = _localiser()  # 0.5 m driven since an exact start: odometry errs by ~2.2 cm (1σ)
    _seed_map(localiser, scene, [camera_pose(np.array([1.0, 1.0, 1.3]), math.radians(40), 0.3)])
    true = camera_pose(np.array([1.5, 1.1, 1.3]), math.radians(40), 0.3)
    frame = _frame(scene, true, _offset(true, 0.35, 0.0, 0.0))
    registration = localiser.register(frame)
    assert not registration.accepted and "jump of 0.35 m" in registration.reason and "σ from odometry" in registration.reason
    # it saw the map and contradicts it, at a pose odometry no longer vouches for: the map keeps out of it
    mapped = len(localiser.map)
    localiser.commit(frame, registration)
    assert len(localiser.map) == mapped


def test_exact_odometry_stays_exact():
    """The prior weighs each registration against odometry: with exact odometry the registrations'
    centimetre-level scatter is damped instead of taken (before the prior: up to 1.4 cm of ATE on the
    training rooms' replays, now 0.3 mm, docs/localisation.md)."""
    scene = _scene(ROOM)
    localiser = _localiser()
    errors = []
    for k in range(12):  # a tour around the table and cabinet, a frame every ~0.3 m, turning
        angle = 2 * math.pi * k / 12
        true = camera_pose(np.array([2.5 + 1.2 * math.cos(angle), 2.0 + 1.0 * math.sin(angle), 1.3]),
                           angle + math.radians(100), 0.3)
        frame = _frame(scene, true, true)
        registration = localiser.register(frame)
        localiser.commit(frame, registration)
        errors.append(float(np.linalg.norm(registration.T_map_cam[:3, 3] - true[:3, 3])))
    assert localiser.accepted_frames >= 6
    assert max(errors) < 0.003, errors


def test_information_floor_of_hand_made_correspondences():
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(-1, 1, (300, 2)), np.zeros(300)])
    up = np.tile([0.0, 0.0, 1.0], (300, 1))
    assert information_floor(plane, up) == pytest.approx(0.0, abs=1e-9)
    corner = np.vstack([plane, plane[:, [2, 0, 1]], plane[:, [1, 2, 0]]])
    normals = np.vstack([up, up[:, [2, 0, 1]], up[:, [1, 2, 0]]])
    assert information_floor(corner, normals) > 0.05


def test_a_registration_that_explains_the_frame_worse_than_odometry_keeps_the_prediction(monkeypatch):
    """ICP can slide into a wrong minimum (on a training room's replay: 13 cm and 1.9° off an exact
    pose, fitness 0.61, accepted by the gate); the frame's truncated residual at odometry's pose then
    beats the registered one's, and the frame confirms the prediction instead of moving it."""
    scene = _scene(ROOM)
    localiser = _localiser()
    seen = camera_pose(np.array([1.0, 1.0, 1.3]), math.radians(40), 0.3)
    _seed_map(localiser, scene, [seen])
    true = camera_pose(np.array([1.3, 1.1, 1.3]), math.radians(45), 0.3)
    slid = _offset(true, 0.13, 0.0, 1.9)
    icp = localiser._icp
    monkeypatch.setattr(localiser, "_icp", lambda points, guess: (slid, *icp(points, guess)[1:]))
    registration = localiser.register(_frame(scene, true, true))
    assert registration.accepted, registration.reason
    np.testing.assert_allclose(registration.T_map_cam, true, atol=1e-9)
    monkeypatch.undo()
    odom = _offset(true, 0.06, -0.04, 1.0)  # a real correction explains the frame better: the prior weighs it in
    corrected = localiser.register(_frame(scene, true, odom))
    assert corrected.accepted
    moved_m = np.linalg.norm(corrected.T_map_cam[:3, 3] - odom[:3, 3])
    assert moved_m > 0.001 and np.linalg.norm(corrected.T_map_cam[:3, 3] - true[:3, 3]) < np.linalg.norm(
        odom[:3, 3] - true[:3, 3])
