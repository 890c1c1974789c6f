"""Pure pursuit: the velocity commands that take a differential-drive base along a path (docs/ros2.md).

The follower steers toward the point ``lookahead_m`` further along the path than the robot's
projection on it (Coulter, "Implementation of the Pure Pursuit Path Tracking Algorithm",
CMU-RI-TR-92-01, 1992: curvature ``2 sin(alpha) / L``), turns on the spot first when that point is
far off its heading, slows so that it can stop at the goal, then turns to the final yaw. Every
command respects the speed and acceleration limits, the last (zero) one included: the follower
brakes inside the goal tolerance before it reports done. No I/O: :func:`step` maps a state, the
pose and the control period to the next state and command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from common.geometry import wrap_angle
from common.messages import RobotPose


@dataclass
class PursuitConfig:
    """The follower's gains and limits."""

    lookahead_m: float = 0.3
    """Distance along the path from the robot's projection to the point it steers at, metres."""
    max_linear_mps: float = 0.3
    """Forward speed limit, m/s (the follower never reverses)."""
    max_angular_rps: float = 1.0
    """Turn rate limit, rad/s."""
    max_linear_accel_mps2: float = 0.5
    """Forward acceleration and braking limit, m/s²."""
    max_angular_accel_rps2: float = 2.0
    """Turn acceleration limit, rad/s²."""
    goal_tolerance_m: float = 0.05
    """The goal is reached within this distance of the path's last point, metres."""
    yaw_tolerance_deg: float = 3.0
    """The final yaw is reached within this angle, degrees."""
    rotate_in_place_deg: float = 60.0
    """Turn on the spot (no forward speed) while the lookahead point is further off the heading, degrees."""
    yaw_gain: float = 2.0
    """Turn rate per radian of heading error when turning on the spot, 1/s."""

    def __post_init__(self) -> None:
        for name in ("lookahead_m", "max_linear_mps", "max_angular_rps", "max_linear_accel_mps2",
                     "max_angular_accel_rps2", "goal_tolerance_m", "yaw_tolerance_deg", "yaw_gain"):
            if not getattr(self, name) > 0:
                raise ValueError(f"pursuit.{name}: expected > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Command:
    """One velocity command."""

    linear_mps: float = 0.0
    """Forward speed, m/s."""
    angular_rps: float = 0.0
    """Turn rate about +z, rad/s (positive turns left)."""


@dataclass(frozen=True)
class PursuitState:
    """The follower's progress along one path."""

    path: np.ndarray
    """(N, 2) points to pass, x y metres, the robot's start first."""
    final_yaw: float | None
    """Heading to face at the end, radians (None: any)."""
    segment: int = 0
    """Index of the path segment the robot was last projected on (progress never goes back)."""
    command: Command = Command()
    """The last command given (the acceleration limits start from it)."""
    phase: str = "track"
    """``track`` the path, ``align`` to the final yaw, or ``done``."""


def start(waypoints: np.ndarray, pose: RobotPose, final_yaw: float | None) -> PursuitState:
    """A follower of ``waypoints`` (N, 2) from ``pose``, then to ``final_yaw`` (radians or None)."""
    waypoints = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2) if np.size(waypoints) else np.zeros((0, 2))
    if not np.isfinite(waypoints).all():
        raise ValueError("waypoints: expected finite (N, 2) metres")
    if final_yaw is not None and not math.isfinite(final_yaw):
        raise ValueError(f"final_yaw: expected finite radians or None, got {final_yaw}")
    path = np.vstack([[pose.x, pose.y], waypoints])
    return PursuitState(path=path, final_yaw=final_yaw)


def _project(path: np.ndarray, segment: int, position: np.ndarray) -> tuple[int, np.ndarray]:
    """The segment (from ``segment`` on) nearest ``position`` and the nearest point on it."""
    best, best_point, best_distance = segment, path[segment], math.inf
    for index in range(segment, len(path) - 1):
        a, b = path[index], path[index + 1]
        length2 = float(np.dot(b - a, b - a))
        t = 0.0 if length2 < 1e-12 else float(np.clip(np.dot(position - a, b - a) / length2, 0.0, 1.0))
        point = a + t * (b - a)
        distance = float(np.linalg.norm(position - point))
        if distance < best_distance - 1e-9:
            best, best_point, best_distance = index, point, distance
    return best, best_point


def _lookahead_point(path: np.ndarray, segment: int, projection: np.ndarray, distance_m: float) -> np.ndarray:
    """The point ``distance_m`` along the path after ``projection`` on ``segment`` (or the path's end)."""
    point, left = projection, distance_m
    for index in range(segment, len(path) - 1):
        end = path[index + 1]
        length = float(np.linalg.norm(end - point))
        if length >= left:
            return point + (end - point) * (left / length)
        point, left = end, left - length
    return path[-1]


def _ramp(target: float, previous: float, limit: float) -> float:
    """``target`` moved no further than ``limit`` from ``previous``."""
    return float(np.clip(target, previous - limit, previous + limit))


def _braking_speed(remaining: float, tolerance: float, accel: float) -> float:
    """The speed from which the base can still stop by ``tolerance / 2`` before the target."""
    return math.sqrt(2.0 * accel * max(remaining - tolerance / 2.0, 0.0))


def _turn_rate(error: float, config: PursuitConfig, tolerance: float) -> float:
    """Turn rate toward a heading ``error`` radians away: proportional, capped, braking in time."""
    magnitude = min(config.max_angular_rps, config.yaw_gain * abs(error),
                    _braking_speed(abs(error), tolerance, config.max_angular_accel_rps2))
    return math.copysign(magnitude, error)


def step(state: PursuitState, pose: RobotPose, dt_s: float, config: PursuitConfig) -> tuple[PursuitState, Command]:
    """The next state and command, the robot at ``pose`` (odometry frame) and ``dt_s`` until the next step."""
    if not dt_s > 0:
        raise ValueError(f"dt_s: expected > 0, got {dt_s}")
    if state.phase == "done":
        return state, Command()
    previous = state.command
    position = np.array([pose.x, pose.y])
    segment, phase = state.segment, state.phase
    linear, angular = 0.0, 0.0
    if phase == "track":
        segment, projection = _project(state.path, segment, position)
        remaining = float(np.linalg.norm(state.path[-1] - position))
        if remaining > config.goal_tolerance_m:
            target = _lookahead_point(state.path, segment, projection, config.lookahead_m)
            if np.linalg.norm(target - position) < 1e-9:
                target = state.path[-1]
            offset = target - position
            heading_error = float(wrap_angle(math.atan2(offset[1], offset[0]) - pose.yaw))
            if abs(heading_error) > math.radians(config.rotate_in_place_deg):
                angular = _turn_rate(heading_error, config, 0.0)
            else:
                distance = float(np.linalg.norm(offset))
                curvature = 2.0 * math.sin(heading_error) / distance
                linear = min(config.max_linear_mps,
                             _braking_speed(remaining, config.goal_tolerance_m, config.max_linear_accel_mps2))
                if abs(curvature) > 1e-9:
                    linear = min(linear, config.max_angular_rps / abs(curvature))
                angular = linear * curvature
        elif previous == Command():
            phase = "align" if state.final_yaw is not None else "done"
    if phase == "align":
        error = float(wrap_angle(state.final_yaw - pose.yaw))
        tolerance = math.radians(config.yaw_tolerance_deg)
        if abs(error) > tolerance:
            angular = _turn_rate(error, config, tolerance)
        elif previous == Command():
            phase = "done"
    command = Command(_ramp(linear, previous.linear_mps, config.max_linear_accel_mps2 * dt_s),
                      _ramp(angular, previous.angular_rps, config.max_angular_accel_rps2 * dt_s))
    return replace(state, segment=segment, command=command, phase=phase), command
