"""A ROS 2 mobile base through zenoh-bridge-ros2dds: odometry in, velocity commands out (docs/ros2.md).

:class:`Ros2Base` is the capture rig's ``Base`` (services.capture.rig) for any base that takes
``geometry_msgs/Twist`` on ``cmd_vel`` and publishes ``nav_msgs/Odometry`` on ``odom``: ``move``
follows the waypoints with pure pursuit (:mod:`.pursuit`) on the odometry, publishing a Twist every
control period, and returns honestly whether it got there. It refuses a path that leaves the
geofence before moving, and stops (zero velocity, several times) when the odometry goes silent,
the base leaves the fence, the time runs out, the depth shows an obstacle ahead, or anything raises.
Between moves it publishes nothing, so the base's own cmd_vel timeout holds it still.

Poses are in the base's odometry frame: it drifts, and this base does not correct it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from common.logs import event
from common.messages import RobotPose
from services.capture.backends import Move
from services.capture.ros2 import pursuit
from services.capture.ros2.messages import (
    OdometrySample,
    RosMessageError,
    decode_odometry,
    encode_twist,
    ros_key,
)
from services.capture.ros2.odometry import OdometryTracking

log = logging.getLogger(__name__)

RESTORE_TOLERANCE_M = 0.5
"""A checkpointed pose further than this from the odometry's means the base's odometry restarted."""


@dataclass
class Ros2BaseConfig:
    """A ROS 2 base behind a zenoh-bridge-ros2dds."""

    namespace: str = ""
    """The bridge's ``namespace`` option (prefix of every key; "" or "/" for none)."""
    cmd_vel_topic: str = "cmd_vel"
    """Topic of the base's geometry_msgs/Twist velocity commands."""
    odom_topic: str = "odom"
    """Topic of the base's nav_msgs/Odometry."""
    control_hz: float = 20.0
    """Rate of velocity commands while moving, Hz (well above the base's cmd_vel timeout)."""
    pursuit: pursuit.PursuitConfig = field(default_factory=pursuit.PursuitConfig)
    """The path follower: lookahead, speed and acceleration limits, goal tolerances."""
    geofence: list[list[float]] = field(default_factory=list)
    """Polygon (x, y) in the odometry frame, metres, the base must stay inside; empty: none."""
    obstacle_stop_m: float = 0.4
    """Stop when depth shows something closer than this ahead (base +x from the base origin),
    metres; 0 turns the check off (and the need for depth frames with it)."""
    robot_width_m: float = 0.45
    """Width of the corridor ahead checked for obstacles, metres."""
    obstacle_min_height_m: float = 0.05
    """Points lower than this above the floor are floor, not obstacles, metres."""
    obstacle_max_height_m: float = 1.5
    """Points higher than this clear the robot, metres."""
    obstacle_stride_px: int = 4
    """Every this many pixels in each direction are checked (the check's cost), pixels."""
    depth_max_age_s: float = 0.5
    """A move with the obstacle check on stops when no depth frame came for this long, seconds."""
    odom_timeout_s: float = 0.5
    """A move stops when no odometry came for this long, seconds."""
    move_timeout_s: float = 120.0
    """A move stops, not reached, after this long, seconds."""
    connect_timeout_s: float = 5.0
    """How long the constructor waits for the first odometry, seconds."""
    stop_repeats: int = 3
    """Zero-velocity commands published by a stop, one per control period."""

    def __post_init__(self) -> None:
        for name in ("control_hz", "odom_timeout_s", "move_timeout_s", "connect_timeout_s", "depth_max_age_s",
                     "robot_width_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ros2 base {name}: expected > 0, got {getattr(self, name)}")
        if self.obstacle_stop_m < 0 or self.obstacle_stride_px < 1 or self.stop_repeats < 1:
            raise ValueError("ros2 base: obstacle_stop_m >= 0, obstacle_stride_px >= 1 and stop_repeats >= 1 expected")
        if self.geofence and (np.asarray(self.geofence, dtype=np.float64).ndim != 2
                              or np.asarray(self.geofence).shape[1] != 2 or len(self.geofence) < 3):
            raise ValueError(f"ros2 base geofence: expected >= 3 points (x, y), got {self.geofence}")


# ---------------------------------------------------------------- pure checks


def inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(N,) bool: which ``points`` (N, 2) lie inside ``polygon`` (M, 2) (even-odd rule; any winding)."""
    points, polygon = np.asarray(points, dtype=np.float64).reshape(-1, 2), np.asarray(polygon, dtype=np.float64)
    if polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3:
        raise ValueError(f"polygon: expected (M >= 3, 2), got {polygon.shape}")
    x, y = points[:, :1], points[:, 1:]
    a, b = polygon, np.roll(polygon, -1, axis=0)
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(crosses & (x < x_cross), axis=1) % 2) == 1


def _segments_cross(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(M,) bool: whether segment p-q properly crosses each fence edge a[i]-b[i]."""
    def orientation(u, v, w):
        return np.sign((v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0]))
    return ((orientation(p, q, a) * orientation(p, q, b) < 0)
            & (orientation(a, b, p[None]) * orientation(a, b, q[None]) < 0))


def fence_violation(path: np.ndarray, fence: np.ndarray) -> str | None:
    """Why ``path`` (N, 2: the start then the waypoints, metres) leaves ``fence`` (M, 2), or None.

    Every point must be inside, and no leg may cross a fence edge (a leg between two inside points
    of a non-convex fence can still cut a corner out of it).
    """
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    fence = np.asarray(fence, dtype=np.float64)
    outside = ~inside_polygon(path, fence)
    if outside.any():
        index = int(np.argmax(outside))
        what = "the start" if index == 0 else f"waypoint {index - 1}"
        return f"{what} ({path[index, 0]:.2f}, {path[index, 1]:.2f}) is outside the geofence"
    edges_a, edges_b = fence, np.roll(fence, -1, axis=0)
    for index in range(len(path) - 1):
        if _segments_cross(path[index], path[index + 1], edges_a, edges_b).any():
            return f"the leg to waypoint {index} crosses the geofence"
    return None


def nearest_obstacle_m(depth_m: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, width_m: float,
                       min_height_m: float, max_height_m: float, stride: int = 1) -> float:
    """How far ahead the nearest obstacle is: the smallest base-frame x (metres) of the depth points
    in the corridor ahead (x > 0, |y| <= width_m / 2, min_height_m <= z <= max_height_m); inf if none.

    ``depth_m``: (H, W) depth along the optical axis, metres (0, NaN or inf: no depth); ``K``: (3, 3)
    intrinsics of its grid; ``T_base_cam``: (4, 4) optical frame (x right, y down, z forward) in
    the base frame (x forward, y left, z up, on the floor); every ``stride``-th pixel is used. What
    the camera cannot see (closer than its minimum range, outside its view) does not count.
    """
    depth_m = np.asarray(depth_m, dtype=np.float64)
    K, T_base_cam = np.asarray(K, dtype=np.float64), np.asarray(T_base_cam, dtype=np.float64)
    if depth_m.ndim != 2:
        raise ValueError(f"depth_m: expected (H, W), got {depth_m.shape}")
    if K.shape != (3, 3) or T_base_cam.shape != (4, 4):
        raise ValueError(f"K: expected (3, 3), got {K.shape}; T_base_cam: expected (4, 4), got {T_base_cam.shape}")
    if stride < 1:
        raise ValueError(f"stride: expected >= 1, got {stride}")
    rows, cols = np.mgrid[0:depth_m.shape[0]:stride, 0:depth_m.shape[1]:stride]
    z = depth_m[rows, cols]
    valid = np.isfinite(z) & (z > 0)
    z, u, v = z[valid], cols[valid], rows[valid]
    points_cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    points = points_cam @ T_base_cam[:3, :3].T + T_base_cam[:3, 3]
    ahead = ((points[:, 0] > 0) & (np.abs(points[:, 1]) <= width_m / 2)
             & (points[:, 2] >= min_height_m) & (points[:, 2] <= max_height_m))
    return float(points[ahead, 0].min()) if ahead.any() else math.inf


# ---------------------------------------------------------------- the base


class Ros2Base(OdometryTracking):
    """The capture rig's ``Base`` over a Zenoh session to a zenoh-bridge-ros2dds (see the module doc).

    The session is the caller's (the capture service's); :meth:`close` undeclares what this base
    declared and leaves the session open. The constructor waits for the first odometry and raises
    ``TimeoutError`` naming the key when none comes.
    """

    def __init__(self, config: Ros2BaseConfig, session: zenoh.Session):
        self.config = config
        self._fence = np.asarray(config.geofence, dtype=np.float64).reshape(-1, 2)
        self.cmd_vel_key = ros_key(config.namespace, config.cmd_vel_topic)
        self.odom_key = ros_key(config.namespace, config.odom_topic)
        self._period_s = 1.0 / config.control_hz
        self._lock = threading.Lock()
        self._odometry_arrived = threading.Condition(self._lock)
        self._halted = threading.Event()
        """Set by stop(): a move under way ends at its next control period."""
        self._latest: OdometrySample | None = None
        self._received_s = -math.inf
        self._distance_m = self._motion_s = 0.0
        self._obstacle: tuple[float, float] | None = None
        """(distance ahead m, time.monotonic() of the depth frame) of the last depth observed."""
        self.rejected = 0
        """Odometry payloads that did not decode."""
        self._publisher = session.declare_publisher(self.cmd_vel_key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                    priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        try:
            self._subscriber = session.declare_subscriber(self.odom_key, self._on_odometry)
            self._wait_first_odometry()
        except BaseException:
            self._publisher.undeclare()
            if hasattr(self, "_subscriber"):
                self._subscriber.undeclare()
            raise

    def _wait_first_odometry(self) -> None:
        with self._odometry_arrived:
            if not self._odometry_arrived.wait_for(lambda: self._latest is not None, self.config.connect_timeout_s):
                raise TimeoutError(f"ros2 base: no nav_msgs/Odometry on {self.odom_key!r} within "
                                   f"{self.config.connect_timeout_s} s ({self.rejected} undecodable); is the "
                                   "zenoh-bridge-ros2dds up, connected, and its namespace the configured "
                                   f"{self.config.namespace!r}?")

    def _on_odometry(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: decoding one Odometry (< 1 kB, bounded) and keeping it is all it does."""
        try:
            odometry = decode_odometry(sample.payload.to_bytes())
        except RosMessageError as exc:
            with self._lock:
                self.rejected += 1
                if self.rejected in (1, 10, 100) or self.rejected % 1000 == 0:
                    event(log, logging.WARNING, "odometry rejected", key=self.odom_key, count=self.rejected,
                          error=str(exc))
            return
        with self._odometry_arrived:
            self._track(odometry)
            self._received_s = time.monotonic()
            self._odometry_arrived.notify_all()

    # ------------------------------------------------------------ Base protocol

    def observe_depth(self, depth: np.ndarray, depth_scale: float, K: np.ndarray, T_base_cam: np.ndarray) -> None:
        """The latest depth frame, for the obstacle stop: ``depth`` (H, W) in ``depth_scale`` metres
        per unit (0 = none), ``K`` (3, 3), ``T_base_cam`` (4, 4) the optical frame in the base frame.
        Thread-safe: a camera's receiving thread may call it while a move runs."""
        config = self.config
        distance = nearest_obstacle_m(np.asarray(depth, dtype=np.float64) * depth_scale, K, T_base_cam,
                                      config.robot_width_m, config.obstacle_min_height_m,
                                      config.obstacle_max_height_m, config.obstacle_stride_px)
        with self._lock:
            self._obstacle = (distance, time.monotonic())

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move:
        """Follow ``waypoints`` (N, 2, odometry frame, metres), then face ``final_yaw`` (radians,
        None: any). ``camera_pitch`` is ignored: the camera's mount is fixed. Stops the base on
        any exception before raising it."""
        started = time.monotonic()
        self._halted.clear()
        try:
            return self._follow(waypoints, final_yaw)
        except BaseException:
            self.stop()
            raise
        finally:
            with self._lock:
                self._motion_s += time.monotonic() - started

    def _follow(self, waypoints: np.ndarray, final_yaw: float | None) -> Move:
        pose = self.pose
        state = pursuit.start(waypoints, pose, final_yaw)
        if len(self._fence):
            refusal = fence_violation(state.path, self._fence)
            if refusal is not None:
                return Move(reached=False, pose=pose, detail=f"refused before moving: {refusal}")
        deadline = time.monotonic() + self.config.move_timeout_s
        tick = time.monotonic()
        while True:
            with self._lock:
                pose, odometry_age = self._latest.pose, time.monotonic() - self._received_s
                obstacle = self._obstacle
            now = time.monotonic()
            failure = None
            if self._halted.is_set():
                failure = "stopped"
            elif odometry_age > self.config.odom_timeout_s:
                failure = f"lost odometry: none on {self.odom_key!r} for {odometry_age:.2f} s"
            elif now > deadline:
                failure = f"timeout: not there after {self.config.move_timeout_s:.0f} s"
            elif len(self._fence) and not inside_polygon([[pose.x, pose.y]], self._fence)[0]:
                failure = f"left the geofence at ({pose.x:.2f}, {pose.y:.2f})"
            if failure is None:
                state, command = pursuit.step(state, pose, self._period_s, self.config.pursuit)
                if state.phase == "done":
                    self.stop()
                    return Move(reached=True, pose=self.pose)
                if command.linear_mps > 0 and self.config.obstacle_stop_m > 0:
                    failure = self._obstacle_failure(obstacle, now)
            if failure is not None:
                self.stop()
                return Move(reached=False, pose=self.pose, detail=failure)
            self._publisher.put(encode_twist(command.linear_mps, command.angular_rps))
            tick = max(tick + self._period_s, time.monotonic() - self._period_s)
            time.sleep(max(0.0, tick - time.monotonic()))

    def _obstacle_failure(self, obstacle: tuple[float, float] | None, now: float) -> str | None:
        """Why driving forward must stop now (an obstacle, or no fresh depth to see one), or None."""
        config = self.config
        if obstacle is None or now - obstacle[1] > config.depth_max_age_s:
            return (f"no depth frame for the obstacle stop in the last {config.depth_max_age_s} s "
                    "(obstacle_stop_m 0 drives without it)")
        if obstacle[0] < config.obstacle_stop_m:
            return f"obstacle {obstacle[0]:.2f} m ahead (stop distance {config.obstacle_stop_m} m)"
        return None

    def restore(self, pose: RobotPose, camera_pitch: float) -> None:
        """A real base is where its odometry says: nothing is moved. A checkpoint far from the
        odometry pose (its odometry restarted since) is logged, as the scan's poses then jump."""
        now = self.pose
        if math.hypot(now.x - pose.x, now.y - pose.y) > RESTORE_TOLERANCE_M:
            event(log, logging.WARNING, "the base's odometry is far from the checkpoint: its odometry frame "
                  "restarted?", odometry=(now.x, now.y), checkpoint=(pose.x, pose.y))

    def stop(self) -> None:
        """Publish zero velocity ``stop_repeats`` times, one control period apart; a move under way
        (on another thread) ends, not reached, at its next control period."""
        self._halted.set()
        for index in range(self.config.stop_repeats):
            if index:
                time.sleep(self._period_s)
            self._publisher.put(encode_twist(0.0, 0.0))

    def close(self) -> None:
        """Stop, then undeclare the publisher and subscriber (the session stays the caller's)."""
        try:
            self.stop()
        finally:
            self._subscriber.undeclare()
            self._publisher.undeclare()
