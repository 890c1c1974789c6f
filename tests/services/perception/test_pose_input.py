"""Network inputs (services/perception/pose/input.py): nested FPS order and normalisation."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from common.geometry import yaw_matrix
from services.perception.pose.input import PoseInputConfig, footprint_yaw, nested_fps_order, normalise_scan


def fps_set(points: np.ndarray, count: int) -> set[tuple[float, ...]]:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return {tuple(p) for p in np.asarray(cloud.farthest_point_down_sample(count).points)}


def test_prefixes_are_farthest_point_samples():
    points = np.random.default_rng(0).random((900, 3)) * [2.0, 1.0, 0.5]
    order = nested_fps_order(points, 256, 64, 16)
    assert len(order) == len(set(order.tolist())) == 256
    chosen = points[order]
    assert {tuple(p) for p in chosen} == fps_set(points, 256)
    assert {tuple(p) for p in chosen[:64]} == fps_set(chosen, 64)
    assert {tuple(p) for p in chosen[:16]} == fps_set(chosen[:64], 16)


def test_normalised_scan_is_centred_unit_radius_and_deterministic():
    rng = np.random.default_rng(1)
    points = rng.random((5000, 3)) * [1.0, 0.5, 0.8] + [3.0, -2.0, 0.1]
    config = PoseInputConfig(n_points=256, cap_points=2000, n_tokens=64, n_coarse=16)
    scan = normalise_scan(points, floor_z=0.0, config=config)
    assert scan.points.shape == (256, 3) and scan.points.dtype == np.float32
    world = scan.points.astype(np.float64) * scan.scale @ scan.frame.T + scan.centre
    along = world @ scan.frame
    assert np.allclose((along.min(0) + along.max(0)) / 2, scan.centre @ scan.frame, atol=1e-6)
    assert np.linalg.norm(scan.points, axis=1).max() == pytest.approx(1.0, abs=1e-6)
    assert scan.floor_height == pytest.approx(-scan.centre[2] / scan.scale)
    again = normalise_scan(points, floor_z=0.0, config=config)
    assert np.array_equal(scan.points, again.points)


def test_small_clouds_keep_every_point_then_repeat():
    points = np.random.default_rng(2).random((50, 3))
    scan = normalise_scan(points, 0.0, PoseInputConfig(n_points=128, n_tokens=32, n_coarse=8))
    world = {tuple(np.round(p, 5)) for p in scan.points.astype(np.float64) * scan.scale @ scan.frame.T + scan.centre}
    assert scan.points.shape == (128, 3)
    assert world == {tuple(np.round(p, 5)) for p in points}


def test_bad_clouds_are_rejected():
    with pytest.raises(ValueError, match=r"expected \(N, 3\)"):
        normalise_scan(np.zeros((10, 2)), 0.0)
    with pytest.raises(ValueError, match="finite"):
        normalise_scan(np.full((3, 3), np.nan), 0.0)


def test_local_axes_follow_the_footprint(box_scan):
    points, _ = box_scan([1.2, 0.5, 0.7], 2.1, (1.0, -1.0), n=2000)  # 2.1 rad = 0.529 rad + a quarter turn
    assert footprint_yaw(points) == pytest.approx(2.1 - np.pi / 2, abs=1e-3)
    scan = normalise_scan(points, 0.0, PoseInputConfig(n_points=512, n_tokens=64, n_coarse=16))
    assert np.allclose(scan.frame, yaw_matrix(2.1 - np.pi / 2), atol=1e-3)
    # the box's sides lie along the local axes: its local extent is the box (seen sides only)
    local = scan.points * scan.scale
    assert np.allclose(local.max(0) - local.min(0), [0.5, 1.2, 0.7], atol=0.01)
    world_axes = normalise_scan(points, 0.0, PoseInputConfig(n_points=512, n_tokens=64, n_coarse=16,
                                                             align_to_footprint=False))
    assert np.array_equal(world_axes.frame, np.eye(3))
