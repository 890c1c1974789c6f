"""Operations on one object's fused partial cloud: outlier removal, connected components, and the
room's structure (floor and walls) taken out.

Run once per view (paper §3: the partial scans are cleaned and re-associated per iteration, not
per frame). Statistical outlier removal is the classical PCL/Open3D filter: a point whose mean
distance to its k nearest neighbours exceeds the cloud's mean of that distance by more than
``std_ratio`` standard deviations goes — here only when that distance also exceeds an absolute
floor, since thin parts (chair legs, lamp poles) are sparser than the surfaces around them
without being noise. Components are 26-connected cells of a coarse voxel
grid, so a cloud splits where an empty gap of at least one cell separates its parts.

A mask's edge bleeds onto what lies behind and below its object: floor pixels at its foot, wall
pixels behind it. Those points sit in thin bands the layout knows — within a few centimetres of
the floor plane or of a wall's plane (either side: a wall's estimate is off by a few cm, while
farther behind it a room that is not convex goes on) — where an object's own visible surface
rarely is (what touches a wall faces it, what stands on the floor meets it in a few cm of leg),
so :func:`off_structure` drops them before they widen the object's box or glue it to a neighbour.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from common.messages import Wall
from services.fusion.voxels import column_bounds, voxel_indices


def _check_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {points.shape}")
    return points


def statistical_inliers(points: np.ndarray, neighbours: int, std_ratio: float,
                        min_distance_m: float = 0.0) -> np.ndarray:
    """Boolean (N,) keep-mask of ``points`` (N, 3) after statistical outlier removal.

    A point goes when its mean distance to its ``neighbours`` nearest points exceeds both the
    cloud's mean of that distance plus ``std_ratio`` standard deviations and ``min_distance_m``.
    Clouds with no more than ``neighbours`` points are kept whole (too few for statistics).
    """
    points = _check_points(points)
    if neighbours < 1 or std_ratio <= 0:
        raise ValueError(f"expected neighbours >= 1 and std_ratio > 0, got {neighbours}, {std_ratio}")
    if len(points) <= neighbours:
        return np.ones(len(points), dtype=bool)
    distances, _ = cKDTree(points).query(points, k=neighbours + 1)
    mean_distance = distances[:, 1:].mean(axis=1)
    threshold = max(mean_distance.mean() + std_ratio * mean_distance.std(), min_distance_m)
    return mean_distance <= threshold


def off_structure(points: np.ndarray, floor_z: float, walls: Sequence[Wall], floor_margin_m: float,
                  wall_margin_m: float) -> np.ndarray:
    """Boolean (N,) keep-mask of ``points`` (N, 3): False within ``floor_margin_m`` above the floor
    (or below it), and within ``wall_margin_m`` of a wall's plane, inside the wall's length."""
    points = _check_points(points)
    keep = points[:, 2] >= floor_z + floor_margin_m
    for wall in walls:
        start, end = np.asarray(wall.p0, dtype=np.float64), np.asarray(wall.p1, dtype=np.float64)
        length = float(np.linalg.norm(end - start))
        if length == 0:
            continue
        direction = (end - start) / length
        relative = points[:, :2] - start
        along = relative @ direction
        across = relative @ np.array([-direction[1], direction[0]])
        keep &= ~((np.abs(across) <= wall_margin_m) & (along >= 0) & (along <= length))
    return keep


def connected_components(points: np.ndarray, cell_m: float) -> np.ndarray:
    """Component index (N,) int of each point, 0 for the largest component, 1 the next, ...

    Points are binned into cells of side ``cell_m``; occupied cells sharing a face, edge or corner
    belong to one component.
    """
    points = _check_points(points)
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = voxel_indices(points, cell_m)
    lower, upper = column_bounds(cells)
    cells -= lower.astype(np.int64)
    occupied = np.zeros(tuple((upper - lower).astype(np.int64) + 1), dtype=bool)
    occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    labelled, count = ndimage.label(occupied, structure=np.ones((3, 3, 3), dtype=bool))
    point_labels = labelled[cells[:, 0], cells[:, 1], cells[:, 2]] - 1
    sizes = np.bincount(point_labels, minlength=count)
    rank = np.empty(count, dtype=np.int64)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(count)
    return rank[point_labels]
