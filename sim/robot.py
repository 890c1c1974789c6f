"""The simulated mobile base: a disc robot carrying the camera (paper §6.1).

The paper's robot (Habitat's agent; a Fetch in the real world) moves between viewpoints; ours is
a disc of radius 0.25 m that follows waypoint paths by turning in place toward the next waypoint
at 90°/s and then driving straight at 0.5 m/s — the speeds TC charges motion time with (docs/metrics.md).
The camera sits above the disc centre at 1.2–1.5 m with a downward pitch.

Collisions are checked in 2D: the robot is a column as tall as its camera, so anything standing
on the floor blocks it. Its free space is the floor polygon shrunk by the radius minus every
object footprint (the convex hull of the object's vertices projected on the floor) grown by the
radius; a straight drive is sampled every centimetre and, when a sample collides, stops within
0.1 mm before the contact (bisection from the last free sample), reporting failure. A disc
turning in place cannot newly collide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely

from common.geometry import camera_pose, wrap_angle
from common.messages import RobotPose

if TYPE_CHECKING:
    from sim.world import World


@dataclass(frozen=True)
class RobotConfig:
    """The disc base and its camera mount."""

    radius_m: float = 0.25
    """Disc radius, metres."""
    camera_height_m: float = 1.3
    """Camera height above the floor, metres (1.2–1.5 m)."""
    camera_pitch_deg: float = 15.0
    """Default camera tilt below the horizon, degrees."""
    max_camera_pitch_deg: float = 60.0
    """Largest tilt the mount allows either way, degrees."""
    linear_speed_m_s: float = 0.5
    """Driving speed, metres per second (docs/metrics.md)."""
    angular_speed_deg_s: float = 90.0
    """Turning speed in place, degrees per second (docs/metrics.md)."""
    collision_step_m: float = 0.01
    """Spacing of the collision samples along a straight drive, metres."""

    def __post_init__(self) -> None:
        if self.radius_m <= 0 or self.camera_height_m <= 0 or self.collision_step_m <= 0:
            raise ValueError("robot: radius, camera height and collision step must be > 0")
        if self.linear_speed_m_s <= 0 or self.angular_speed_deg_s <= 0:
            raise ValueError("robot: speeds must be > 0")
        if abs(self.camera_pitch_deg) > self.max_camera_pitch_deg:
            raise ValueError(f"robot: camera pitch {self.camera_pitch_deg}° beyond ±{self.max_camera_pitch_deg}°")


@dataclass
class MoveResult:
    """What one move did."""

    reached: bool
    """True when the whole path and the final turn were executed."""
    pose: RobotPose
    """Where the robot stands now."""
    distance_m: float
    """Path length driven by this move, metres."""
    motion_s: float
    """Motion time of this move (turns + drives), seconds."""
    detail: str = ""
    """Why the move stopped, when it did not reach its goal."""


class RobotFreeSpace:
    """Where the disc robot's centre may be: inside the walls, clear of every object footprint."""

    def __init__(self, floor: shapely.Polygon, footprints: dict[str, shapely.Geometry], radius_m: float) -> None:
        self.radius_m = radius_m
        self._inside_walls = floor.buffer(-radius_m, quad_segs=32)
        self._footprints = footprints
        self._grown = {name: shape.buffer(radius_m, quad_segs=32) for name, shape in footprints.items()}
        blocked = shapely.union_all(list(self._grown.values())) if self._grown else shapely.Polygon()
        self.region = self._inside_walls.difference(blocked)
        """The free region of centre positions (a shapely geometry)."""
        shapely.prepare(self.region)

    @classmethod
    def of_world(cls, world: World, config: RobotConfig) -> RobotFreeSpace:
        """The free space of a world: obstacles are the objects reaching below the camera."""
        footprints = {obj.spec_id: shapely.MultiPoint(np.asarray(obj.mesh.vertices)[:, :2]).convex_hull
                      for obj in world.objects if obj.mesh.bounds[0, 2] < config.camera_height_m}
        return cls(world.floor_polygon, footprints, config.radius_m)

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: whether the disc centred at each of ``xy`` (N, 2) touches nothing."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"xy: expected (N, 2), got {xy.shape}")
        return shapely.contains_xy(self.region, xy[:, 0], xy[:, 1])

    def obstruction(self, xy: np.ndarray) -> str:
        """What the disc centred at ``xy`` (2,) touches: an object id, else ``"wall"``."""
        point = shapely.Point(*np.asarray(xy, dtype=np.float64))
        for name, grown in self._grown.items():
            if grown.intersects(point):
                return name
        return "wall"


def turn_time_s(from_yaw: float, to_yaw: float, config: RobotConfig) -> float:
    """Seconds to turn in place the short way from one heading to another."""
    return abs(float(wrap_angle(to_yaw - from_yaw))) / math.radians(config.angular_speed_deg_s)


def follow_path(start: RobotPose, waypoints: np.ndarray, final_yaw: float | None,
                free_space: RobotFreeSpace, config: RobotConfig) -> MoveResult:
    """Drive through ``waypoints`` (N, 2), turning in place before each leg, then turn to ``final_yaw``.

    Legs shorter than a millimetre are skipped (a path may start at the robot's own position).
    A leg that would collide stops just before the contact and the move reports failure with
    the obstruction, never a fake arrival. ``final_yaw`` None keeps the last heading.
    """
    waypoints = np.asarray(waypoints, dtype=np.float64)
    if waypoints.size == 0:
        waypoints = waypoints.reshape(0, 2)
    if waypoints.ndim != 2 or waypoints.shape[1] != 2 or not np.isfinite(waypoints).all():
        raise ValueError(f"waypoints: expected finite (N, 2), got {waypoints.shape}")
    x, y, yaw = start.x, start.y, start.yaw
    distance_m = motion_s = 0.0
    if not free_space.is_free(np.array([[x, y]]))[0]:
        return MoveResult(False, RobotPose(x=x, y=y, yaw=yaw), 0.0, 0.0,
                          f"start pose ({x:.3f}, {y:.3f}) collides with {free_space.obstruction((x, y))}")
    for target in waypoints:
        leg = target - (x, y)
        length = float(np.hypot(*leg))
        if length < 1e-3:
            continue
        heading = math.atan2(leg[1], leg[0])
        motion_s += turn_time_s(yaw, heading, config)
        yaw = heading
        steps = max(1, math.ceil(length / config.collision_step_m))
        samples = np.array([x, y]) + np.outer(np.arange(1, steps + 1) / steps, leg)
        blocked = np.flatnonzero(~free_space.is_free(samples))
        if blocked.size:
            first = blocked[0]
            stop = last_free_point(samples[first - 1] if first > 0 else np.array([x, y]), samples[first],
                                   free_space)
            driven = float(np.hypot(*(stop - (x, y))))
            distance_m += driven
            motion_s += driven / config.linear_speed_m_s
            x, y = float(stop[0]), float(stop[1])
            return MoveResult(False, RobotPose(x=x, y=y, yaw=yaw), distance_m, motion_s,
                              f"blocked by {free_space.obstruction(samples[first])} at "
                              f"({samples[first][0]:.2f}, {samples[first][1]:.2f}); stopped at ({x:.2f}, {y:.2f})")
        distance_m += length
        motion_s += length / config.linear_speed_m_s
        x, y = float(target[0]), float(target[1])
    if final_yaw is not None:
        motion_s += turn_time_s(yaw, final_yaw, config)
        yaw = float(wrap_angle(final_yaw))
    return MoveResult(True, RobotPose(x=x, y=y, yaw=yaw), distance_m, motion_s)


def last_free_point(free: np.ndarray, blocked: np.ndarray, free_space: RobotFreeSpace,
                    tolerance_m: float = 1e-4) -> np.ndarray:
    """The point nearest ``blocked`` on the segment from ``free`` (2,) that is still free, by bisection."""
    while np.hypot(*(blocked - free)) > tolerance_m:
        middle = (free + blocked) / 2
        if free_space.is_free(middle[None])[0]:
            free = middle
        else:
            blocked = middle
    return free


def robot_camera_pose(pose: RobotPose, pitch: float, config: RobotConfig) -> np.ndarray:
    """``T_world_cam`` (4, 4) of the camera above the disc centre, looking along the heading."""
    return camera_pose(np.array([pose.x, pose.y, config.camera_height_m]), pose.yaw, pitch)
