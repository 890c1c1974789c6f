"""The simulated RGB-D camera: pinhole intrinsics and the projections both renderers need.

The default is an Intel RealSense D435i with depth aligned to its colour stream at 640x480
(fx = fy ≈ 615 px, principal point at the image centre), the camera the paper's real-robot
experiments use (paper §6.1). Pixel coordinates follow OpenCV: pixel (u, v) = (column, row), the
centre of the top-left pixel at (0, 0); the camera frame is x right, y down, z forward (docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole intrinsics and clipping planes of the colour-aligned depth camera."""

    width: int = 640
    """Image width, pixels."""
    height: int = 480
    """Image height, pixels."""
    fx: float = 615.0
    """Focal length along x, pixels (D435i colour at 640x480)."""
    fy: float = 615.0
    """Focal length along y, pixels."""
    cx: float = 320.0
    """Principal point column, pixels."""
    cy: float = 240.0
    """Principal point row, pixels."""
    near_m: float = 0.05
    """Near clipping plane of the rasteriser, metres."""
    far_m: float = 20.0
    """Far clipping plane of the rasteriser, metres (beyond any room; range limits are noise's job)."""

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"camera: expected a positive image size, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"camera: expected positive focal lengths, got fx={self.fx}, fy={self.fy}")
        if not 0 < self.near_m < self.far_m:
            raise ValueError(f"camera: expected 0 < near < far, got {self.near_m}, {self.far_m}")

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def resized(self, width: int, height: int) -> CameraConfig:
        """The same camera at another resolution (intrinsics scaled, pixel centres kept aligned)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=width, height=height, fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5)


def pixel_rays(camera: CameraConfig) -> np.ndarray:
    """Ray directions (H, W, 3) float64 in the camera frame with z = 1, one per pixel centre.

    A point at depth z along pixel (u, v)'s ray is ``z * rays[v, u]``, so a ray parameter in
    units of this direction is depth along the optical axis.
    """
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    return np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                     np.ones(u.shape)], axis=-1)


def back_project(depth_m: np.ndarray, camera: CameraConfig, T_world_cam: np.ndarray) -> np.ndarray:
    """World points (H, W, 3) of a depth image (H, W) in metres (zero depth gives the camera centre)."""
    if depth_m.shape != (camera.height, camera.width):
        raise ValueError(f"depth: expected ({camera.height}, {camera.width}), got {depth_m.shape}")
    points_cam = pixel_rays(camera) * depth_m[..., None]
    return points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def opengl_projection(camera: CameraConfig, column_offset: float = 0.5, row_offset: float = 0.5) -> np.ndarray:
    """OpenGL projection matrix (4, 4) reproducing the pinhole K on a rasteriser's pixel grid.

    An OpenGL camera looks down -z with y up. The rasteriser samples image column i at NDC
    x = 2(i + column_offset)/W - 1 and image row r (from the top) at NDC y = 1 - 2(r + row_offset)/H;
    a standard GL rasteriser samples pixel centres, offsets (0.5, 0.5). The matrix makes those
    samples see exactly along the OpenCV ray of pixel (u, v) = (i, r).
    """
    w, h, n, f = camera.width, camera.height, camera.near_m, camera.far_m
    return np.array([
        [2 * camera.fx / w, 0.0, 1 - 2 * (camera.cx + column_offset) / w, 0.0],
        [0.0, 2 * camera.fy / h, 2 * (camera.cy + row_offset) / h - 1, 0.0],
        [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
        [0.0, 0.0, -1.0, 0.0],
    ])


def opengl_view(T_world_cam: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (4, 4): world -> OpenGL camera (x right, y up, z backward)."""
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    if T_world_cam.shape != (4, 4):
        raise ValueError(f"T_world_cam: expected (4, 4), got {T_world_cam.shape}")
    cv_to_gl = np.diag([1.0, -1.0, -1.0, 1.0])
    return cv_to_gl @ np.linalg.inv(T_world_cam)


def linearise_depth_buffer(buffer: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """Metric depth along the optical axis from an OpenGL depth buffer in [0, 1].

    z = far * near / (far - (far - near) * d), the inverse of the perspective depth mapping of
    :func:`opengl_projection`; d = 1 (nothing drawn) gives ``far``.
    """
    d = np.asarray(buffer, dtype=np.float64)
    n, f = camera.near_m, camera.far_m
    return f * n / (f - (f - n) * d)
