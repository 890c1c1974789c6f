"""What a ROS 2 base reports of itself from the nav_msgs/Odometry it receives (Ros2Base, Nav2Base)."""

from __future__ import annotations

import math
import threading

from common.messages import Odometry, RobotPose
from services.capture.ros2.messages import OdometrySample


class OdometryTracking:
    """The base's pose by its latest odometry and the path length the odometry adds up.

    A base keeps ``_latest`` (None until the first sample), ``_distance_m`` and ``_motion_s``
    under ``_lock``, and calls :meth:`_track` (holding the lock) with every decoded sample."""

    _lock: threading.Lock | threading.Condition
    _latest: OdometrySample | None
    _distance_m: float
    _motion_s: float

    def _track(self, odometry: OdometrySample) -> None:
        """Take a new sample: the path length grows by its distance from the previous one."""
        if self._latest is not None:
            self._distance_m += math.hypot(odometry.pose.x - self._latest.pose.x, odometry.pose.y - self._latest.pose.y)
        self._latest = odometry

    @property
    def pose(self) -> RobotPose:
        """The base's pose in its odometry frame, by its latest odometry."""
        with self._lock:
            return self._latest.pose

    @property
    def odometry(self) -> Odometry:
        """Path length by the odometry and time spent in moves, since construction."""
        with self._lock:
            return Odometry(distance_m=self._distance_m, motion_s=self._motion_s)
