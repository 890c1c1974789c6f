"""Classical object pose: a gravity-aligned minimum-area OBB of the partial cloud (docs/architecture.md).

The counterpart of the paper's pose network (§4.2), a fallback, an ablation and the bar the
network must beat. Steps, for one object's partial cloud (world frame) and the floor height:

1. outliers: points with fewer than ``min_neighbours`` others within ``neighbour_radius_m``
   (flying pixels that the depth noise shifted off the object's silhouette) are dropped, then the
   ``trim_fraction`` most extreme heights at either end;
2. footprint: the minimum-area rectangle of the points' floor projection (``cv2.minAreaRect``
   over their convex hull, rotating calipers);
3. axes: x takes the rectangle's longer side, except for categories whose depth exceeds their
   width (beds and toilets: the catalog's proportions), where y does; the category is the
   request's most likely one;
4. amodal height: the box reaches from the floor when the lowest point is within
   ``floor_snap_m`` of it or the category always stands on the floor (everything but displays
   and lamps, which also stand on furniture); otherwise from the lowest point; up to the highest;
5. facing, only where it is evident: for categories with a back (chairs, sofas, beds, toilets),
   when the points' top height in one end third of the footprint (along x or y) exceeds that in
   the opposite third by more than ``backrest_ratio`` of the box height, that end is the back
   (+y) and -y faces the other one; ``front_known`` is True only then. Otherwise the yaw is known
   modulo 180° and the box says so (the relation step may still turn boxes' backs to walls).

The shape feature is a fixed 8 x 8 x 8 occupancy grid of the points normalised into the box
(1 where a cell holds a point), flattened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from common.obb import OBB


@dataclass
class ClassicalPoseConfig:
    """Parameters of the minimum-area OBB estimator."""

    neighbour_radius_m: float = 0.04
    """Radius of the isolated-point filter, metres."""
    min_neighbours: int = 2
    """Points with fewer neighbours within the radius are outliers."""
    trim_fraction: float = 0.005
    """Fraction of the points trimmed at either end of the height range."""
    floor_snap_m: float = 0.15
    """A box whose lowest point is this close to the floor reaches down to it, metres."""
    floor_categories: tuple[str, ...] = ("chair", "table", "desk", "sofa", "bed", "cabinet", "bookshelf",
                                         "nightstand", "trash_bin", "toilet", "bathtub", "plant")
    """Categories that always stand on the floor (their boxes reach it whatever is hidden)."""
    depth_longer_categories: tuple[str, ...] = ("bed", "toilet")
    """Categories deeper (y) than wide (x) in the catalog: their y-axis takes the longer side."""
    backrest_categories: tuple[str, ...] = ("chair", "sofa", "bed", "toilet")
    """Categories whose back is taller than their front (backrest, headboard, cistern)."""
    backrest_ratio: float = 0.15
    """Height difference between the two end thirds, as a fraction of the box height, that makes
    the facing evident."""
    descriptor_cells: int = 8
    """Cells per side of the occupancy descriptor (feature length = cells³)."""
    min_points: int = 4
    """Fewest points an estimate needs (after filtering the original cloud is used)."""


def remove_isolated_points(points: np.ndarray, radius_m: float, min_neighbours: int) -> np.ndarray:
    """``points`` (N, 3) without those having fewer than ``min_neighbours`` others within ``radius_m``."""
    if len(points) == 0 or min_neighbours <= 0:
        return points
    counts = cKDTree(points).query_ball_point(points, radius_m, return_length=True) - 1
    return points[counts >= min_neighbours]


def footprint_rectangle(points_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Minimum-area rectangle of floor points (N, 2): centre (2,), side lengths (2,), yaw of side 0."""
    if points_xy.ndim != 2 or points_xy.shape[1] != 2 or len(points_xy) < 1:
        raise ValueError(f"points_xy: expected (N >= 1, 2), got {points_xy.shape}")
    origin = points_xy.mean(axis=0)
    hull = cv2.convexHull((points_xy - origin).astype(np.float32))
    rectangle = cv2.minAreaRect(hull)
    corners = cv2.boxPoints(rectangle).astype(np.float64)
    side_0, side_1 = corners[1] - corners[0], corners[2] - corners[1]
    sides = np.array([np.linalg.norm(side_0), np.linalg.norm(side_1)])
    return origin + corners.mean(axis=0), sides, math.atan2(side_0[1], side_0[0])


def most_likely_category(category_scores: dict[str, float]) -> str:
    """The highest-scoring category ("" when there is none)."""
    return max(category_scores, key=category_scores.get) if category_scores else ""


def estimate_obb(points: np.ndarray, floor_z: float, category: str = "",
                 config: ClassicalPoseConfig | None = None) -> OBB:
    """The amodal gravity-aligned OBB of one object's partial cloud (N, 3), world frame (module docstring)."""
    config = config or ClassicalPoseConfig()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {points.shape}")
    if len(points) < config.min_points or not np.isfinite(points).all():
        raise ValueError(f"points: expected >= {config.min_points} finite points, got {len(points)}")
    kept = remove_isolated_points(points, config.neighbour_radius_m, config.min_neighbours)
    kept = kept if len(kept) >= config.min_points else points
    low, high = np.quantile(kept[:, 2], [config.trim_fraction, 1 - config.trim_fraction])
    kept = kept[(kept[:, 2] >= low) & (kept[:, 2] <= high)]
    centre_xy, sides, yaw = footprint_rectangle(kept[:, :2])
    x_is_long = category not in config.depth_longer_categories
    if (sides[0] >= sides[1]) != x_is_long:
        sides, yaw = sides[::-1], yaw + math.pi / 2
    yaw = math.remainder(yaw, math.pi)  # the facing is unknown so far: keep yaw in [-pi/2, pi/2]
    if low - floor_z <= config.floor_snap_m or category in config.floor_categories:
        low = min(low, floor_z)
    extents = np.array([max(sides[0], 1e-3), max(sides[1], 1e-3), max(high - low, 1e-3)])
    box = OBB.from_yaw([*centre_xy, (low + high) / 2], yaw, extents)
    if category in config.backrest_categories:
        box = _face_away_from_back(box, kept, config)
    return box


def _face_away_from_back(box: OBB, points: np.ndarray, config: ClassicalPoseConfig) -> OBB:
    """The box turned so that +y points to its taller end third (its back), when that is evident.

    All four horizontal directions of the footprint are tried (chairs are nearly square, so the
    longer side says little about where their back is); the box's x and y swap when the back
    lies along its x-axis.
    """
    local = box.to_local(points)
    best, best_difference = None, config.backrest_ratio * box.extents[2]
    for axis in (0, 1):
        third = box.extents[axis] / 6
        ends = [local[local[:, axis] > third, 2], local[local[:, axis] < -third, 2]]
        if len(ends[0]) == 0 or len(ends[1]) == 0:
            continue
        for sign, (back, front) in ((1.0, ends), (-1.0, ends[::-1])):
            if back.max() - front.max() > best_difference:
                best, best_difference = (axis, sign), back.max() - front.max()
    if best is None:
        return box
    axis, sign = best
    # +y must point along sign * (box axis ``axis``): the box's +x axis is at yaw, +y at yaw + pi/2.
    back_yaw = box.yaw + (0.0 if axis == 0 else math.pi / 2) + (0.0 if sign > 0 else math.pi)
    extents = box.extents[[1, 0, 2]] if axis == 0 else box.extents
    return OBB.from_yaw(box.center, math.remainder(back_yaw - math.pi / 2, 2 * math.pi), extents, front_known=True)


def occupancy_descriptor(points: np.ndarray, box: OBB, cells: int = 8) -> np.ndarray:
    """(cells³,) float32: 1 where a cell of the box (normalised to the unit cube) holds a point."""
    if cells < 1:
        raise ValueError(f"cells: expected >= 1, got {cells}")
    unit = box.to_local(points) / box.extents + 0.5
    index = np.clip(np.floor(unit * cells).astype(np.int64), 0, cells - 1)
    grid = np.zeros((cells, cells, cells), np.float32)
    grid[index[:, 0], index[:, 1], index[:, 2]] = 1.0
    return grid.ravel()


def classical_pose(points: np.ndarray, floor_z: float, category_scores: dict[str, float] | None = None,
                   config: ClassicalPoseConfig | None = None) -> tuple[OBB, np.ndarray]:
    """(amodal OBB, occupancy descriptor) of one object's partial cloud (N, 3)."""
    config = config or ClassicalPoseConfig()
    box = estimate_obb(points, floor_z, most_likely_category(category_scores or {}), config)
    return box, occupancy_descriptor(np.asarray(points, dtype=np.float64), box, config.descriptor_cells)

