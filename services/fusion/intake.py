"""Frame intake: validate an RGBDFrame and back-project it into what fusion consumes (paper §3).

The paper fuses every RGB-D frame with its Mask R-CNN instances into per-object partial scans and
projects the fused cloud to the ground for the occupancy grid. This module does the per-frame
first half: it rejects frames that would corrupt the memory (NaN or non-rigid pose, shapes that
disagree with width/height, no valid depth, intrinsics that are not a plausible pinhole) with a
reason, then back-projects depth with K and ``T_world_cam`` in one vectorised pass per use:

- grid points: a regular pixel subsample of every valid depth (the occupancy grid and the
  layout need coverage, not density), each flagged as belonging to a segmented object or not;
- detections: the points of each instance label, from a denser subsample, with the label's
  category, score and category distribution (labels are arbitrary per frame; identity is association's job).

Invalid depth (0, nearer than ``min_depth_m`` or farther than ``max_depth_m``) is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from common.geometry import is_rigid
from common.messages import RGBDFrame


class FrameRejected(ValueError):
    """A frame that must not enter the memory; the message says why."""


@dataclass
class IntakeConfig:
    """Which frames are accepted and how densely they are back-projected."""

    min_depth_m: float = 0.1
    """Nearer depths are invalid, metres."""
    max_depth_m: float = 5.0
    """Farther depths are invalid, metres (beyond a D435i's reliable indoor range)."""
    grid_columns: int = 160
    """Columns of the pixel subsample whose points feed the grid and layout (stride = width // this)."""
    object_columns: int = 320
    """Columns of the pixel subsample whose points feed object clouds (stride = width // this)."""
    max_focal_widths: float = 20.0
    """Largest accepted focal length, in image widths (fx, fy <= this * width)."""


@dataclass
class Detection:
    """One instance label of one frame, back-projected."""

    label: int
    """The frame's mask value (arbitrary per frame)."""
    category: str
    score: float
    """Segmenter confidence in [0, 1]."""
    points: np.ndarray
    """(N, 3) float32 world points of the label's valid pixels (subsampled)."""
    category_scores: dict[str, float] = field(default_factory=dict)
    """The segmenter's distribution over categories (empty: all of it on ``category``)."""


@dataclass
class Observation:
    """What one accepted frame contributes."""

    camera_position: np.ndarray
    """(3,) world position of the camera centre, metres."""
    grid_points: np.ndarray
    """(M, 3) float32 world points of a pixel subsample of all valid depth."""
    grid_on_object: np.ndarray
    """(M,) bool, True where the pixel carries an instance label."""
    detections: list[Detection]


def check_frame(frame: RGBDFrame, config: IntakeConfig) -> None:
    """Raise :class:`FrameRejected` with the reason when ``frame`` must not be fused."""
    height, width = frame.height, frame.width
    for name, array in (("depth", frame.depth), ("color", frame.color), ("instance_mask", frame.instance_mask)):
        if array is not None and array.shape[:2] != (height, width):
            raise FrameRejected(f"{name} is {array.shape[:2]}, frame says {height}x{width} (HxW)")
    pose = np.asarray(frame.T_world_cam, dtype=np.float64)
    if not np.isfinite(pose).all():
        raise FrameRejected("T_world_cam has NaN or infinite entries")
    if not is_rigid(pose):
        raise FrameRejected("T_world_cam is not a rigid transform")
    K = np.asarray(frame.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise FrameRejected(f"K is not a finite 3x3 matrix: {K.tolist()}")
    if not (np.allclose(K[1, 0], 0) and np.allclose(K[2], [0, 0, 1])):
        raise FrameRejected(f"K is not a pinhole matrix (rows 2-3 must be [0 fy cy], [0 0 1]): {K.tolist()}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    max_focal = config.max_focal_widths * width
    if not (0 < fx <= max_focal and 0 < fy <= max_focal):
        raise FrameRejected(f"focal lengths fx={fx}, fy={fy} outside (0, {max_focal:.0f}] px")
    if not (0 <= cx < width and 0 <= cy < height):
        raise FrameRejected(f"principal point ({cx}, {cy}) outside the {width}x{height} image")
    if not np.any(frame.depth):
        raise FrameRejected("depth is all zero")


@lru_cache(maxsize=8)
def _pixel_rays(K_entries: tuple[float, ...], width: int, height: int, stride: int) -> np.ndarray:
    """Camera-frame rays (h * w, 3) float32 with z = 1 through every ``stride``-th pixel centre,
    row-major."""
    fx, skew, cx, _, fy, cy = K_entries[:6]
    v, u = np.mgrid[0:height:stride, 0:width:stride].astype(np.float64)
    y = (v - cy) / fy
    x = (u - cx - skew * y) / fx
    rays = np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32).reshape(-1, 3)
    rays.setflags(write=False)
    return rays


def back_project(depth_m: np.ndarray, rays: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """World points (N, 3) float32 of depths ``depth_m`` (N,) along camera rays ``rays`` (N, 3)."""
    if rays.ndim != 2 or rays.shape[1] != 3 or depth_m.shape != rays.shape[:1]:
        raise ValueError(f"expected depth (N,) and rays (N, 3), got {depth_m.shape} and {rays.shape}")
    points_cam = rays * depth_m[:, None]
    rotation = T_world_cam[:3, :3].astype(np.float32)
    return points_cam @ rotation.T + T_world_cam[:3, 3].astype(np.float32)


def _subsample(frame: RGBDFrame, columns: int, config: IntakeConfig, objects_only: bool = False
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Valid depths (N,) m, their rays (N, 3) and mask labels (N,) on a pixel subsample (only the
    labelled pixels when ``objects_only``)."""
    stride = max(1, frame.width // max(columns, 1))
    rays = _pixel_rays(tuple(float(k) for k in np.asarray(frame.K).ravel()), frame.width, frame.height, stride)
    depth = frame.depth[::stride, ::stride].ravel()
    scale = frame.depth_scale
    valid = (depth >= np.ceil(config.min_depth_m / scale)) & (depth <= np.floor(config.max_depth_m / scale))
    labels = None if frame.instance_mask is None else frame.instance_mask[::stride, ::stride].ravel()
    if objects_only and labels is not None:
        valid &= labels > 0
    pixels = np.flatnonzero(valid)
    depth_m = depth[pixels].astype(np.float32) * np.float32(scale)
    return depth_m, rays[pixels], None if labels is None else labels[pixels]


def camera_points(frame: RGBDFrame, columns: int, config: IntakeConfig) -> np.ndarray:
    """Camera-frame points (N, 3) float32 of the valid depth on a ``columns``-wide pixel subsample."""
    depth_m, rays, _ = _subsample(frame, columns, config)
    return rays * depth_m[:, None]


def _detections(frame: RGBDFrame, config: IntakeConfig) -> list[Detection]:
    """Per-label world points of the frame's instance mask (labels without an InstanceLabel ignored)."""
    if frame.instance_mask is None or not frame.labels:
        return []
    depth_m, rays, labels = _subsample(frame, config.object_columns, config, objects_only=True)
    if labels.size == 0:
        return []
    order = np.argsort(labels, kind="stable")
    points = back_project(depth_m[order], rays[order], np.asarray(frame.T_world_cam))
    present, starts = np.unique(labels[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    described = {label.label: label for label in frame.labels}
    detections = []
    for label, start, end in zip(present.tolist(), starts.tolist(), ends.tolist(), strict=True):
        if label in described:
            described_label = described[label]
            detections.append(Detection(label=label, category=described_label.category, score=described_label.score,
                                        points=points[start:end], category_scores=dict(described_label.category_scores)))
    return detections


def observe(frame: RGBDFrame, config: IntakeConfig) -> Observation:
    """Check ``frame`` (raising :class:`FrameRejected`) and back-project it."""
    check_frame(frame, config)
    T_world_cam = np.asarray(frame.T_world_cam, dtype=np.float64)
    depth_m, rays, labels = _subsample(frame, config.grid_columns, config)
    if depth_m.size == 0:
        raise FrameRejected(f"no depth within [{config.min_depth_m}, {config.max_depth_m}] m")
    on_object = np.zeros(depth_m.shape, dtype=bool) if labels is None else labels > 0
    return Observation(camera_position=T_world_cam[:3, 3].copy(),
                       grid_points=back_project(depth_m, rays, T_world_cam), grid_on_object=on_object,
                       detections=_detections(frame, config))
