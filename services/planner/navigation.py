"""Where the robot can go from where it stands, on one scene state's occupancy grid (paper §5.2).

A :class:`Navigator` is built once per planning step: the cells a disc robot may stand on (known
free — or unknown but in the blind ring right around the robot — and clear of the undilated
obstacle layer by the robot radius, see :mod:`common.grid_search`),
the travel cost from the robot to every cell (one Dijkstra; unreachable = infinity), and the
A* path to the chosen goal. A goal is valid only on a reachable cell, so it is never inside an
obstacle or in unknown space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from common.grid_search import (
    GridFrame,
    GridPath,
    cost_field,
    nearest_traversable,
    plan_path,
    traversable_cells,
)
from common.messages import FREE, UNKNOWN, OccupancyGrid, RobotPose


@dataclass
class NavigationConfig:
    """Robot geometry for reachability."""

    robot_radius_m: float = 0.25
    """Radius of the disc base, metres (the sim robot's)."""
    start_snap_m: float = 0.5
    """The robot's own footprint is often unseen: the search starts from the nearest traversable
    cell within this distance, metres."""
    failed_radius_m: float = 0.3
    """No goal within this distance of a target the base failed to reach before, metres."""
    blind_radius_m: float = 0.5
    """Unknown cells this close to the robot count as free to drive away through, metres: the
    camera, 1.3 m up, never sees the floor right around its own base (fusion frees only the
    base's disc), and the robot would otherwise be walled in by that ring (ours). At least; the
    scan loop widens it to the floor the camera cannot see at its steepest tilt (a fixed mount
    that cannot tilt for its look-around views sees the floor only from farther away), so the
    base's own obstacle stop then guards that ring."""
    blocked_radius_m: float = 0.1
    """Where the base was blocked, a disc of this radius just ahead of where it stopped counts as
    an obstacle from then on, metres (an obstacle the camera had not seen: the base drives where it
    does not look)."""
    goal_clearance_m: float = 0.25
    """A goal keeps this far from unknown cells, metres, so the base does not stop against an
    obstacle not seen yet (paths may pass closer: they run through known-free cells only)."""


def blocking_point(path: np.ndarray, stop_xy: np.ndarray, ahead_m: float) -> np.ndarray | None:
    """The point (2,) ``ahead_m`` beyond ``stop_xy`` (2,) in the direction the path (K, 2) was
    heading there: where a base that stopped short of its goal met what blocked it; None if
    the path gives no direction."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    stop_xy = np.asarray(stop_xy, dtype=np.float64)
    if len(path) == 0:
        return None
    following = path[0]
    if len(path) >= 2:
        start, end = path[:-1], path[1:]
        along = end - start
        t = np.clip(np.einsum("ij,ij->i", stop_xy - start, along) / np.maximum((along**2).sum(axis=1), 1e-12), 0, 1)
        distance = np.linalg.norm(start + t[:, None] * along - stop_xy, axis=1)
        segment = len(distance) - 1 - int(np.argmin(distance[::-1]))  # the later one at a shared vertex
        following = end[segment]
    heading = following - stop_xy
    length = float(np.linalg.norm(heading))
    return None if length < 1e-6 else stop_xy + ahead_m * heading / length


class Navigator:
    """Reachability and travel cost from the robot's pose on one occupancy grid."""

    def __init__(self, grid: OccupancyGrid, robot: RobotPose, config: NavigationConfig,
                 failed_targets: np.ndarray | None = None, blocked_points: np.ndarray | None = None):
        self.grid = grid
        self.robot = robot
        self.config = config
        self.failed_targets = np.zeros((0, 2)) if failed_targets is None else np.asarray(failed_targets).reshape(-1, 2)
        blocked = np.zeros((0, 2)) if blocked_points is None else np.asarray(blocked_points, dtype=np.float64).reshape(-1, 2)
        self.frame = GridFrame(np.asarray(grid.origin, dtype=np.float64), float(grid.resolution),
                               tuple(grid.cells.shape))
        self.known_free = grid.cells == FREE
        rows, cols = np.indices(self.frame.shape)
        centres = self.frame.to_world(np.stack([rows, cols], axis=-1))
        blind = (grid.cells == UNKNOWN) & (np.hypot(centres[..., 0] - robot.x, centres[..., 1] - robot.y)
                                           <= config.blind_radius_m)
        obstacles = np.asarray(grid.obstacles, dtype=bool).copy()
        for point in blocked:
            obstacles |= np.hypot(centres[..., 0] - point[0], centres[..., 1] - point[1]) <= config.blocked_radius_m
        self.traversable = traversable_cells(self.known_free | blind, obstacles, grid.resolution,
                                             config.robot_radius_m)
        unknown = grid.cells == UNKNOWN
        self.unknown_distance_m = (ndimage.distance_transform_edt(~unknown) * grid.resolution if unknown.any()
                                   else np.full(self.frame.shape, np.inf))
        self.start_cell = self._start_cell()
        if self.start_cell is None:
            self.cost_m = np.full(self.frame.shape, np.inf)
        else:
            self.cost_m = cost_field(self.traversable, self.start_cell) * grid.resolution

    def _start_cell(self) -> tuple[int, int] | None:
        cell = self.frame.to_cell(np.array([self.robot.x, self.robot.y]))
        if not self.frame.contains(cell):
            return None
        return nearest_traversable(self.traversable, (int(cell[0]), int(cell[1])),
                                   self.config.start_snap_m / self.frame.resolution)

    @property
    def robot_xy(self) -> np.ndarray:
        return np.array([self.robot.x, self.robot.y])

    def cost_at(self, xy: np.ndarray) -> np.ndarray:
        """Travel cost (m) (N,) from the robot to world points ``xy`` (N, 2); inf where unreachable."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        cells = self.frame.to_cell(xy)
        inside = self.frame.contains(cells)
        costs = np.full(len(xy), np.inf)
        costs[inside] = self.cost_m[cells[inside, 0], cells[inside, 1]]
        return costs

    def reachable(self, xy: np.ndarray) -> np.ndarray:
        """Mask (N,) of world points (N, 2) that are valid goals: on reachable traversable cells,
        clear of unknown cells and away from every target the base failed to reach."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        valid = np.isfinite(self.cost_at(xy))
        cells = self.frame.to_cell(xy[valid])
        valid[valid] = self.unknown_distance_m[cells[:, 0], cells[:, 1]] >= self.config.goal_clearance_m
        for failed in self.failed_targets:
            valid &= np.linalg.norm(xy - failed, axis=1) > self.config.failed_radius_m
        return valid

    def reachable_cells(self) -> np.ndarray:
        """(H, W) bool: cells the robot can drive to."""
        return np.isfinite(self.cost_m)

    def path_to(self, goal_xy: np.ndarray) -> GridPath:
        """The A* drive (simplified to straight legs) from the robot to ``goal_xy`` (2,)."""
        return plan_path(self.traversable, self.frame, self.robot_xy, np.asarray(goal_xy, dtype=np.float64),
                         snap_m=self.config.start_snap_m)

    def nearest_reachable(self, xy: np.ndarray, max_distance_m: float = math.inf) -> np.ndarray | None:
        """Centre (2,) of the valid goal cell (see :meth:`reachable`) nearest world point ``xy`` (2,), or None."""
        centres = self.frame.to_world(np.argwhere(self.reachable_cells()))
        centres = centres[self.reachable(centres)]
        if len(centres) == 0:
            return None
        distance = np.linalg.norm(centres - np.asarray(xy, dtype=np.float64), axis=1)
        best = int(np.argmin(distance))
        return centres[best] if distance[best] <= max_distance_m else None
