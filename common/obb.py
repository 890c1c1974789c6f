"""The oriented bounding box: the pose contract between fusion, perception, retrieval, planner.

Its parts (docs/conventions.md): centre (3, world, m), rotation quaternion (w, x, y, z), extents
(3: x = width, y = depth, z = height in the object's frame, front toward -y), ``front_known``
(False when only the box, not its facing, is estimated), and a fixed corner order: the bottom
face counter-clockwise (seen from above) from (-x, -y), then the top face in the same order.
"""

from __future__ import annotations

import numpy as np

from common.codec import array_field, record
from common.geometry import matrix_yaw, quat_to_matrix, yaw_to_quat

CORNER_SIGNS = np.array([
    [-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
    [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1],
], dtype=np.float64)
"""Unit-cube corner signs in the fixed OBB corner order."""


@record
class OBB:
    """An oriented bounding box in the world frame."""

    center: np.ndarray = array_field("float64", (3,), check="world")
    """Box centre, world frame, metres."""
    rotation: np.ndarray = array_field("float64", (4,), default=(1.0, 0.0, 0.0, 0.0), check="unit_quaternion")
    """Orientation quaternion (w, x, y, z) of the box frame in the world."""
    extents: np.ndarray = array_field("float64", (3,), check="positive")
    """Full side lengths (width x, depth y, height z), metres."""
    front_known: bool = False
    """True when the facing (the -y side) is estimated, not only the box."""

    @classmethod
    def from_yaw(cls, center, yaw: float, extents, front_known: bool = False) -> OBB:
        """A gravity-aligned box rotated by ``yaw`` radians about +z."""
        return cls(center=np.asarray(center, dtype=np.float64), rotation=yaw_to_quat(float(yaw)),
                   extents=np.asarray(extents, dtype=np.float64), front_known=front_known)

    @property
    def matrix(self) -> np.ndarray:
        """Rotation matrix (3, 3) of the box frame."""
        return quat_to_matrix(self.rotation)

    @property
    def yaw(self) -> float:
        """Heading of the box x-axis about +z, radians."""
        return float(matrix_yaw(self.matrix))

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3) in the fixed order."""
        return obb_corners(self.center, self.matrix, self.extents)

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) expressed in the box frame (centre at origin)."""
        return (np.asarray(points, dtype=np.float64) - self.center) @ self.matrix

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask (N,) of the points inside the box grown by ``margin`` metres."""
        local = np.abs(self.to_local(points))
        return np.all(local <= self.extents / 2 + margin, axis=1)


def obb_corners(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Corners (..., 8, 3) of boxes with centres (..., 3), rotations (..., 3, 3), extents (..., 3)."""
    center, rotation, extents = (np.asarray(a, dtype=np.float64) for a in (center, rotation, extents))
    local = CORNER_SIGNS * (extents[..., None, :] / 2)
    return np.einsum("...ij,...kj->...ki", rotation, local) + center[..., None, :]
