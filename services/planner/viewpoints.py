"""Candidate viewpoints around a candidate point: C1 toward the frontier, C2 seeing all its
interest points (paper §5.2, Fig. 8 b).

The robot stands on a circle of 1 m radius around the candidate point and looks at it. C1 is the
position from which the camera looks through the candidate point toward its frontier point (the
most unknown area); C2 is found by sampling the circle on both sides of C1, nearest first, until
every interest point assigned to the candidate is in view. Where no position sees them all, the
one seeing the most (nearest C1 among equals) is used. Positions off the reachable cells are
skipped, so a viewpoint is never inside an obstacle.

"In view" follows the sensor: object and relation points must lie in the camera's 3D frustum
(D435i intrinsics, camera height and pitch from config); frontier points are floor-map points and
count as seen when they fall in the horizontal field of view within range, because the grid is
updated by casting rays in 2D (paper §4.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.geometry import camera_pose
from services.planner.navigation import Navigator


@dataclass
class ViewCameraConfig:
    """The camera the robot scans with, as the planner models it."""

    width_px: int = 640
    """Image width, pixels (D435i colour-aligned depth)."""
    height_px: int = 480
    """Image height, pixels."""
    fx_px: float = 615.0
    """Focal length along x, pixels."""
    fy_px: float = 615.0
    """Focal length along y, pixels."""
    height_m: float = 1.3
    """Camera height above the floor, metres (the sim robot's, 1.2-1.5 m)."""
    pitch_deg: float = 15.0
    """Downward camera tilt sent with every goal, degrees."""
    near_m: float = 0.3
    """Closest useful depth, metres (D435i minimum range)."""
    range_m: float = 4.0
    """Farthest depth that counts as seen, metres."""

    @property
    def pitch(self) -> float:
        """Downward tilt, radians."""
        return math.radians(self.pitch_deg)

    @property
    def half_hfov(self) -> float:
        """Half the horizontal field of view, radians (about 27.5° for the D435i)."""
        return math.atan2(self.width_px / 2, self.fx_px)

    def nearest_floor_m(self, pitch_deg: float) -> float:
        """How far from the base the floor first shows in the image at tilt ``pitch_deg``, metres
        (the lower image edge's ray meets the floor; 0 when it looks straight down or beyond)."""
        lowest = math.radians(pitch_deg) + math.atan2(self.height_px / 2, self.fy_px)
        return 0.0 if lowest >= math.pi / 2 else self.height_m / math.tan(lowest)


@dataclass
class ViewpointConfig:
    """Viewpoint sampling around a candidate point."""

    circle_radius_m: float = 1.0
    """Distance of the robot from its candidate point, metres (paper Fig. 8)."""
    sample_step_deg: float = 15.0
    """Angular step between samples on the circle, degrees."""


@dataclass
class View:
    """A viewpoint: where the base stands and where the camera looks."""

    xy: np.ndarray
    """(2,) world position of the base (m)."""
    yaw: float
    """Heading of the camera's optical axis, radians."""
    seen: int
    """How many of its assigned interest points are in view."""
    assigned: int
    """How many interest points were assigned to it."""


def camera_of(xy: np.ndarray, yaw: float, floor_z: float, camera: ViewCameraConfig) -> np.ndarray:
    """``T_world_cam`` (4, 4) of the camera on a base at ``xy`` (2,) heading ``yaw``."""
    position = np.array([xy[0], xy[1], floor_z + camera.height_m])
    return camera_pose(position, yaw, camera.pitch)


def in_frustum(T_world_cam: np.ndarray, points: np.ndarray, camera: ViewCameraConfig) -> np.ndarray:
    """Mask (..., N) of world points (N, 3) inside the 3D frustum, between near and range, of each
    camera ``T_world_cam`` (..., 4, 4)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {points.shape}")
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    local = np.einsum("...ji,...nj->...ni", T_world_cam[..., :3, :3], points - T_world_cam[..., None, :3, 3])
    depth = local[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.abs(local[..., 0] / depth) * camera.fx_px
        v = np.abs(local[..., 1] / depth) * camera.fy_px
    return (depth >= camera.near_m) & (depth <= camera.range_m) & (u <= camera.width_px / 2) & (v <= camera.height_px / 2)


def in_horizontal_view(xy: np.ndarray, yaw: np.ndarray | float, points_xy: np.ndarray,
                       camera: ViewCameraConfig) -> np.ndarray:
    """Mask (..., N) of floor points (N, 2) within the horizontal field of view and range of bases
    at ``xy`` (..., 2) heading ``yaw`` (...)."""
    points_xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    xy, yaw = np.asarray(xy, dtype=np.float64), np.asarray(yaw, dtype=np.float64)
    offset = points_xy - xy[..., None, :]
    distance = np.hypot(offset[..., 0], offset[..., 1])
    bearing = (np.arctan2(offset[..., 1], offset[..., 0]) - yaw[..., None] + np.pi) % (2 * np.pi) - np.pi
    return (distance >= camera.near_m) & (distance <= camera.range_m) & (np.abs(bearing) <= camera.half_hfov)


def seen_by_views(xy: np.ndarray, yaw: np.ndarray, floor_z: float, points: np.ndarray, on_floor_map: np.ndarray,
                  camera: ViewCameraConfig) -> np.ndarray:
    """(K, N) bool: which of ``points`` (N, 3) each view (bases ``xy`` (K, 2), headings ``yaw`` (K,))
    sees; ``on_floor_map`` (N,) marks frontier points (horizontal test), the rest need the frustum."""
    xy, yaw = np.asarray(xy, dtype=np.float64).reshape(-1, 2), np.asarray(yaw, dtype=np.float64).reshape(-1)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    seen = np.zeros((len(xy), len(points)), dtype=bool)
    if on_floor_map.any():
        seen[:, on_floor_map] = in_horizontal_view(xy, yaw, points[on_floor_map, :2], camera)
    if (~on_floor_map).any():
        cameras = np.stack([camera_of(p, y, floor_z, camera) for p, y in zip(xy, yaw, strict=True)])
        seen[:, ~on_floor_map] = in_frustum(cameras, points[~on_floor_map], camera)
    return seen


def count_in_view(xy: np.ndarray, yaw: float, floor_z: float, points: np.ndarray, on_floor_map: np.ndarray,
                  camera: ViewCameraConfig) -> int:
    """How many of ``points`` (N, 3) one view sees; ``on_floor_map`` (N,) marks frontier points."""
    return int(seen_by_views(np.asarray(xy)[None], np.array([yaw]), floor_z, points, on_floor_map, camera).sum())


def circle_offsets(step_rad: float) -> np.ndarray:
    """Angles (K,) 0, +s, -s, +2s, -2s, ... covering the circle once, nearest first."""
    if step_rad <= 0:
        raise ValueError(f"step: expected > 0, got {step_rad}")
    count = int(math.floor(math.pi / step_rad + 1e-9))
    offsets = [0.0]
    for k in range(1, count + 1):
        offsets.append(k * step_rad)
        if k * step_rad < math.pi - 1e-9:
            offsets.append(-k * step_rad)
    return np.array(offsets)


def best_view(candidate: np.ndarray, frontier_xy: np.ndarray | None, interest: np.ndarray, on_floor_map: np.ndarray,
              floor_z: float, navigator: Navigator, camera: ViewCameraConfig, config: ViewpointConfig) -> View | None:
    """C2 for ``candidate`` (3,): the reachable circle position nearest C1 that sees every assigned
    point of ``interest`` (N, 3), else the one seeing most; None when no position is reachable.

    ``frontier_xy`` (2,) is the frontier point C1 looks toward (None: C1 faces the candidate from
    the robot's side).
    """
    candidate = np.asarray(candidate, dtype=np.float64)
    if candidate.shape != (3,):
        raise ValueError(f"candidate: expected (3,), got {candidate.shape}")
    centre = candidate[:2]
    toward = None if frontier_xy is None else np.asarray(frontier_xy, dtype=np.float64) - centre
    if toward is None or np.hypot(*toward) < 1e-6:
        toward = centre - navigator.robot_xy
    if np.hypot(*toward) < 1e-6:
        toward = np.array([1.0, 0.0])
    first = math.atan2(-toward[1], -toward[0])  # C1 stands opposite the frontier, looking through the candidate
    angles = first + circle_offsets(math.radians(config.sample_step_deg))
    positions = centre + config.circle_radius_m * np.column_stack([np.cos(angles), np.sin(angles)])
    reachable = navigator.reachable(positions)
    if not reachable.any():
        return None
    positions, angles = positions[reachable], angles[reachable]
    yaws = np.arctan2(-np.sin(angles), -np.cos(angles))
    seen = seen_by_views(positions, yaws, floor_z, interest, on_floor_map, camera).sum(axis=1)
    complete = np.flatnonzero(seen == len(interest))
    chosen = int(complete[0]) if len(complete) else int(np.argmax(seen))
    return View(xy=positions[chosen], yaw=float(yaws[chosen]), seen=int(seen[chosen]), assigned=len(interest))
