"""Rotation and rigid-transform helpers shared by every service.

Conventions (docs/conventions.md): quaternions are (w, x, y, z), rotations act on column vectors, poses
are 4x4 ``T_world_x`` matrices mapping x-frame points into the world, angles in radians.
"""

from __future__ import annotations

import numpy as np


def _check_last(array: np.ndarray, size: int, name: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape[-1:] != (size,):
        raise ValueError(f"{name}: expected (..., {size}), got {array.shape}")
    return array


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) in (w, x, y, z); normalises."""
    q = _check_last(quat, 4, "quat")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("quat: zero-norm quaternion")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) (w, x, y, z), w >= 0, from rotation matrices (..., 3, 3)."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"rotation: expected (..., 3, 3), got {r.shape}")
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # Shepperd's method: pick the largest of the four candidate denominators per matrix.
    candidates = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                           1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(candidates, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(candidates, best[..., None], -1)[..., 0], 1e-12)) * 2
    q = np.empty(r.shape[:-2] + (4,))
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s01, s02, s12 = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]
    options = [
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        np.stack([d21 / s, s / 4, s01 / s, s02 / s], -1),
        np.stack([d02 / s, s01 / s, s / 4, s12 / s], -1),
        np.stack([d10 / s, s02 / s, s12 / s, s / 4], -1),
    ]
    for index, option in enumerate(options):
        q = np.where((best == index)[..., None], option, q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def yaw_to_quat(yaw: np.ndarray | float) -> np.ndarray:
    """Quaternion(s) (w, x, y, z) of a rotation by ``yaw`` radians about +z."""
    half = np.asarray(yaw, dtype=np.float64) / 2
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], -1)


def yaw_matrix(yaw: np.ndarray | float) -> np.ndarray:
    """Rotation matrix (..., 3, 3) about +z by ``yaw`` radians."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s, o, i = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2)


def matrix_yaw(rotation: np.ndarray) -> np.ndarray:
    """Heading (radians) of the rotated x-axis projected on the floor plane."""
    r = np.asarray(rotation, dtype=np.float64)
    return np.arctan2(r[..., 1, 0], r[..., 0, 0])


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


TURN_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""The −90° turn about x, (x, y, z) -> (x, z, −y), from our z-up world to a y-up one: glTF's
(services.recorder.exports) and the world Scan2CAD annotations are written in (common.scan2cad)."""


def rotation_angle_deg(a: np.ndarray, b: np.ndarray | None = None) -> float:
    """Angle of the rotation between the orientations of poses ``a`` and ``b`` (4, 4) or (3, 3),
    degrees; of ``a``'s own rotation when ``b`` is None."""
    relative = np.asarray(a)[:3, :3] if b is None else np.asarray(a)[:3, :3].T @ np.asarray(b)[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1.0, 1.0))))


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 rigid transform from a 3x3 rotation and a 3-vector."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {points.shape}")
    return points @ pose[:3, :3].T + pose[:3, 3]


def is_rigid(pose: np.ndarray, tol: float = 1e-4) -> bool:
    """True when ``pose`` is a finite 4x4 rigid transform (orthonormal, det +1, last row 0001)."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        return False
    rotation = pose[:3, :3]
    return (np.allclose(rotation.T @ rotation, np.eye(3), atol=tol)
            and abs(np.linalg.det(rotation) - 1) < tol
            and np.allclose(pose[3], [0, 0, 0, 1], atol=tol))


def camera_pose(position: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """``T_world_cam`` of an OpenCV camera (x right, y down, z forward) at ``position``.

    ``yaw`` is the heading of the optical axis about world +z (0 = looking along +x), ``pitch``
    tilts it down (positive pitch looks toward the floor).
    """
    forward = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(forward, right)
    return make_pose(np.stack([right, down, forward], axis=1), np.asarray(position, dtype=np.float64))


def camera_heading(T_world_cam: np.ndarray) -> tuple[float, float]:
    """(yaw, pitch) of an OpenCV camera's optical axis: the inverse of :func:`camera_pose`'s angles.

    Yaw is the axis's heading about world +z, pitch how far it tilts down (positive looks toward
    the floor); a camera looking straight down keeps the heading of its image's up direction.
    """
    forward = np.asarray(T_world_cam, dtype=np.float64)[:3, 2]
    pitch = float(np.arcsin(np.clip(-forward[2], -1.0, 1.0)))
    if np.hypot(forward[0], forward[1]) < 1e-9:
        up = -np.asarray(T_world_cam, dtype=np.float64)[:3, 1]
        return float(np.arctan2(up[1], up[0])), pitch
    return float(np.arctan2(forward[1], forward[0])), pitch
