"""The map frame as capture sees it: the latest localisation correction (docs/localisation.md).

The planner plans in the map frame (fusion's grid); the base drives by its odometry. Fusion
registers each view against its map and publishes ``T_map_odom``, where the odometry frame sits
in the map; capture turns the planner's map-frame goals into odometry-frame ones with its
inverse, and reports its poses in both frames. A ground robot's correction is planar (x, y, yaw):
fusion projects it before publishing, so a path stays on the floor.
"""

from __future__ import annotations

import numpy as np

from common.geometry import is_rigid, make_pose, matrix_yaw, wrap_angle, yaw_matrix
from common.messages import RobotPose


def planar(T: np.ndarray) -> np.ndarray:
    """The planar part (x, y, yaw about +z) of a rigid transform (4, 4): z, roll and pitch dropped."""
    T = np.asarray(T, dtype=np.float64)
    return make_pose(yaw_matrix(float(matrix_yaw(T[:3, :3]))), np.array([T[0, 3], T[1, 3], 0.0]))


class MapFrame:
    """``T_map_odom`` and the conversions capture needs."""

    def __init__(self, T_map_odom: np.ndarray | None = None):
        self.T_map_odom = np.eye(4) if T_map_odom is None else np.asarray(T_map_odom, dtype=np.float64)
        if not is_rigid(self.T_map_odom):
            raise ValueError(f"T_map_odom: expected a rigid transform, got\n{self.T_map_odom}")

    @property
    def yaw(self) -> float:
        """Rotation of the odometry frame in the map about +z, radians."""
        return float(matrix_yaw(self.T_map_odom[:3, :3]))

    def pose_to_map(self, pose: RobotPose) -> RobotPose:
        """An odometry-frame base pose in the map frame."""
        x, y, _ = self.T_map_odom[:3, :3] @ np.array([pose.x, pose.y, 0.0]) + self.T_map_odom[:3, 3]
        return RobotPose(x=float(x), y=float(y), yaw=float(wrap_angle(pose.yaw + self.yaw)))

    def camera_to_map(self, T_odom_cam: np.ndarray) -> np.ndarray:
        """An odometry-frame camera pose (4, 4) in the map frame."""
        return self.T_map_odom @ T_odom_cam

    def path_to_odom(self, path: np.ndarray) -> np.ndarray:
        """Map-frame waypoints (N, 2) in the odometry frame."""
        path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
        inverse = np.linalg.inv(self.T_map_odom)
        points = np.column_stack([path, np.zeros(len(path))])
        return (points @ inverse[:3, :3].T + inverse[:3, 3])[:, :2]

    def yaw_to_odom(self, yaw: float) -> float:
        """A map-frame heading in the odometry frame."""
        return float(wrap_angle(yaw - self.yaw))

