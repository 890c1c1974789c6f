"""Tests of services/fusion/object_cloud.py: statistical outlier removal and components."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import Wall
from services.fusion.object_cloud import connected_components, off_structure, statistical_inliers


def test_statistical_outlier_removal_drops_stray_points_only():
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0, 0.5, (500, 3))
    strays = np.array([[2.0, 2.0, 2.0], [-1.0, 0.2, 0.2]])
    keep = statistical_inliers(np.vstack([cloud, strays]), neighbours=8, std_ratio=2.0)
    assert not keep[-2:].any()
    assert keep[:-2].mean() > 0.97
    assert statistical_inliers(cloud[:5], neighbours=8, std_ratio=2.0).all()  # too few to judge
    with pytest.raises(ValueError, match="neighbours >= 1"):
        statistical_inliers(cloud, neighbours=0, std_ratio=2.0)


def test_components_are_ranked_by_size_and_separated_by_an_empty_cell():
    big = np.stack(np.meshgrid(np.arange(0, 1, 0.05), np.arange(0, 0.5, 0.05), [0.0], indexing="ij"), -1).reshape(-1, 3)
    small = big[:20] + np.array([2.0, 0.0, 0.0])
    touching = big[:10] + np.array([1.1, 0.0, 0.0])  # 15 cm past the big part's last column: adjacent cell
    labels = connected_components(np.vstack([small, big, touching]), cell_m=0.25)
    np.testing.assert_array_equal(labels[20:], 0)
    np.testing.assert_array_equal(labels[:20], 1)
    assert len(connected_components(np.zeros((0, 3)), 0.25)) == 0


def test_points_on_the_floor_and_on_a_wall_are_structure():
    """A wall along y = 0 from x = 0 to 4 (room on its left, y > 0) and the floor at z = 0.1."""
    wall = Wall(p0=np.array([0.0, 0.0]), p1=np.array([4.0, 0.0]), height=2.5)
    points = np.array([
        [1.0, 1.0, 0.12],   # 2 cm above the floor: floor
        [1.0, 1.0, 0.14],   # 4 cm above it: kept
        [1.0, 0.04, 1.0],   # 4 cm in front of the wall: wall
        [1.0, -0.04, 1.0],  # 4 cm behind it (the estimate is off): wall
        [1.0, 0.06, 1.0],   # 6 cm in front: kept
        [1.0, -0.5, 1.0],   # far behind: another part of a room that is not convex, kept
        [4.5, 0.0, 1.0],    # beyond the wall's end: kept
        [1.0, 1.0, 0.05],   # under the floor: floor
    ])
    keep = off_structure(points, floor_z=0.1, walls=[wall], floor_margin_m=0.03, wall_margin_m=0.05)
    np.testing.assert_array_equal(keep, [False, True, False, False, True, True, True, False])
    np.testing.assert_array_equal(off_structure(points, 0.1, [], 0.03, 0.05), points[:, 2] >= 0.13)
