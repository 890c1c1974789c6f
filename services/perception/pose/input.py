"""From an object's partial cloud to the pose network's input P0 (paper §4.2, first step).

The paper samples n points by farthest-point sampling (FPS) and expresses them in local
coordinates. We cap the cloud at ``cap_points`` (a seeded uniform subset, so FPS stays cheap),
run Open3D's FPS to n, and express the points in a local frame: its axes along the minimum-area
rectangle of the floor projection (the classical estimator's footprint; a yaw only, z stays up),
its origin at the centre of the points' box along them, its unit their radius, so every object
reaches the network at unit size with its sides roughly along the axes whatever its size and
heading in the world. The network's rotation head then predicts the rotation from this frame:
mostly which quarter turn is the front, plus a small correction — a far easier task to learn on a
CPU budget than a heading from scratch. The n points
are put in *nested FPS order*: the first ``n_tokens`` are the FPS sample of the n and the first
``n_coarse`` of those the FPS sample of the tokens, so the encoder's set-abstraction centres are
prefixes (FPS depends on distances only, so the order survives the network's rotation). Clouds
with fewer than n points keep all of them in that order, followed by seeded repeats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from common.geometry import yaw_matrix
from services.perception.classical_pose import footprint_rectangle


@dataclass
class PoseInputConfig:
    """How a partial cloud becomes the network input (paper §4.2: n = 2048 FPS points)."""

    n_points: int = 1024
    """Points after FPS (n); must match the network's ``PoseNetConfig.n_points``."""
    cap_points: int = 4096
    """Seeded uniform subset taken before FPS, points."""
    n_tokens: int = 128
    """Leading points that are the FPS sample of the n (the encoder's tokens)."""
    n_coarse: int = 32
    """Leading points that are the FPS sample of the tokens (the encoder's coarse tokens)."""
    align_to_footprint: bool = True
    """Local axes along the footprint's minimum-area rectangle (else the world's axes)."""
    min_radius_m: float = 0.01
    """Smallest normalising radius, metres (a tiny cloud is not blown up beyond this)."""
    seed: int = 0
    """Seed of the cap subset and the repeats, so inference is deterministic."""


@dataclass
class NormalisedScan:
    """The network input of one object and the frame it is expressed in."""

    points: np.ndarray
    """(n, 3) float32 P0 in nested FPS order: (world - centre) @ frame / scale."""
    centre: np.ndarray
    """(3,) world point of the local origin (the cloud's bounding-box centre in its frame), metres."""
    frame: np.ndarray
    """(3, 3) rotation of the local axes in the world (a yaw)."""
    scale: float
    """Metres per normalised unit (the cloud's radius about ``centre``)."""
    floor_height: float
    """Floor height in the normalised frame: (floor_z - centre_z) / scale."""


def _fps_subset(points: np.ndarray, count: int) -> np.ndarray:
    """Indices (count,) of Open3D's FPS sample of ``points`` (N, 3), in ascending index order."""
    import open3d as o3d

    if count >= len(points):
        return np.arange(len(points))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    sampled = np.asarray(cloud.farthest_point_down_sample(count).points)
    _, indices = cKDTree(points).query(sampled)
    return np.sort(indices)


def nested_fps_order(points: np.ndarray, n_points: int, n_tokens: int, n_coarse: int) -> np.ndarray:
    """Indices (min(N, n_points),) into distinct ``points`` (N, 3): the FPS sample in nested order.

    The first ``n_coarse`` are FPS of the first ``n_tokens``, which are FPS of all returned.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"expected (N, 3), got {points.shape}")
    if not 1 <= n_coarse <= n_tokens <= n_points:
        raise ValueError(f"expected 1 <= n_coarse <= n_tokens <= n_points, got {n_coarse}, {n_tokens}, {n_points}")
    chosen = _fps_subset(points, n_points)
    tokens = chosen[_fps_subset(points[chosen], n_tokens)]
    coarse = tokens[_fps_subset(points[tokens], n_coarse)]
    rest_tokens = np.setdiff1d(tokens, coarse, assume_unique=True)
    rest = np.setdiff1d(chosen, tokens, assume_unique=True)
    return np.concatenate([coarse, rest_tokens, rest])


def normalise_scan(points: np.ndarray, floor_z: float, config: PoseInputConfig | None = None) -> NormalisedScan:
    """P0 of one object's partial cloud ``points`` (N >= 1, 3), world frame, metres."""
    config = config or PoseInputConfig()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"expected (N, 3), got {points.shape}")
    points = np.unique(points[np.isfinite(points).all(axis=1)], axis=0)
    if len(points) == 0:
        raise ValueError("expected at least one finite point")
    rng = np.random.default_rng(config.seed)
    if len(points) > config.cap_points:
        points = points[np.sort(rng.choice(len(points), config.cap_points, replace=False))]
    order = nested_fps_order(points, config.n_points, min(config.n_tokens, len(points)),
                             min(config.n_coarse, len(points)))
    if len(order) < config.n_points:
        order = np.concatenate([order, rng.choice(order, config.n_points - len(order))])
    sampled = points[order]
    frame, centre, scale = local_frame(sampled, config.align_to_footprint, config.min_radius_m)
    return NormalisedScan(points=(((sampled - centre) @ frame) / scale).astype(np.float32), centre=centre,
                          frame=frame, scale=scale, floor_height=(float(floor_z) - float(centre[2])) / scale)


def footprint_yaw(points: np.ndarray) -> float:
    """Heading (rad, in [-pi/4, pi/4)) of a side of the minimum-area rectangle of the floor projection.

    The rectangle's sides give the axes only up to quarter turns; the one closest to the x-axis
    is taken. ``points`` (N >= 1, 3).
    """
    _, _, yaw = footprint_rectangle(np.asarray(points, dtype=np.float64)[:, :2])
    return (yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4


def local_frame(points: np.ndarray, align_to_footprint: bool, min_radius: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(frame (3, 3), centre (3,), scale) such that ``(points - centre) @ frame / scale`` is P0.

    ``frame`` is the yaw rotation of the footprint rectangle's axes (identity when not aligning),
    ``centre`` the centre of the points' bounding box along those axes, ``scale`` the points'
    largest distance from it (at least ``min_radius``), all in the units of ``points`` (N, 3).
    """
    frame = yaw_matrix(footprint_yaw(points)) if align_to_footprint else np.eye(3)
    along = points @ frame
    centre = frame @ ((along.min(axis=0) + along.max(axis=0)) / 2)
    scale = max(float(np.linalg.norm(points - centre, axis=1).max()), min_radius)
    return frame, centre, scale
