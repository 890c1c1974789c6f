"""Scanning a simulated room like the robot does, for training data (paper §4.2, §6.1).

A :class:`ScanRoom` is one generated room loaded for fast scanning: the world's meshes in an
Open3D raycaster (depth + ground-truth ids, no colour), the robot's reachable free space (the
component of the disc robot's free region that holds its start) and the robot's camera height
(one per room: a robot's camera mount does not change). :func:`sample_viewpoint` picks a camera
pose the robot could take to look at a point: standing in reachable free space 0.8-4 m away,
heading at the point and tilted toward it, both with jitter. :func:`segment_view` renders from
a pose and passes the view through the same Handa depth noise and segmentation error model as
:meth:`sim.simulator.Simulator.render`, then back-projects each detected object's mask pixels
into world points — so training clouds are eroded, missed and mislabelled as run-time clouds
are. When only some target objects matter, it runs the noise and the segmenter on the image
window around them (plus a margin wider than the erosion and the lateral noise shift), and the
visible-fraction rule raycasts only them; the targets' results are those of the whole image.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely

from common.geometry import camera_pose
from common.scene_spec import SceneSpec
from sim.camera import CameraConfig, pixel_rays
from sim.noise import DepthNoiseConfig, apply_depth_noise
from sim.render import RaycastRenderer
from sim.robot import RobotConfig, RobotFreeSpace
from sim.segmentation import CONFUSABLE, SegmentationErrorConfig, simulate_segmentation, visible_pixel_counts
from sim.world import World


@dataclass(frozen=True)
class ViewpointConfig:
    """Where the robot stands and how it aims when it looks at something."""

    camera_height_m: tuple[float, float] = (1.2, 1.5)
    """Range of the camera mount height, drawn once per room, metres."""
    distance_m: tuple[float, float] = (0.8, 4.0)
    """Range of the horizontal distance from the robot to the point looked at, metres."""
    heading_jitter_deg: float = 10.0
    """Standard deviation of the heading error around the direction of the point, degrees."""
    pitch_jitter_deg: float = 5.0
    """Standard deviation of the tilt error around the direction of the point, degrees."""
    pitch_range_deg: tuple[float, float] = (-10.0, 60.0)
    """Tilt limits (positive looks down), degrees; the mount allows ±60°."""
    candidates: int = 96
    """Random stand points drawn per viewpoint; None of them free means no viewpoint."""


@dataclass(frozen=True)
class ScanConfig:
    """The sensor, its noise and the segmenter used for training scans (the simulator's defaults)."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    """Intrinsics (D435i at 640x480)."""
    noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    """Handa et al. 2014 depth noise and range limits."""
    segmentation: SegmentationErrorConfig = field(default_factory=SegmentationErrorConfig)
    """The simulated segmenter's error model."""
    viewpoint: ViewpointConfig = field(default_factory=ViewpointConfig)
    robot_radius_m: float = 0.25
    """Radius of the disc robot whose free space the stand points must lie in, metres."""


@dataclass
class ObjectView:
    """What the segmenter made of one object in one view."""

    points: np.ndarray
    """(N, 3) float32 world points back-projected from its mask (valid noisy depth only)."""
    category: str
    """The category the segmenter named (possibly a confusion)."""
    score: float
    mask_px: int
    """Pixels in its mask."""


@dataclass
class SegmentedView:
    """One noisy, segmented view."""

    T_world_cam: np.ndarray
    """(4, 4) camera pose."""
    visible_px: dict[int, int]
    """Ground-truth visible pixels of every object in view (instance id -> pixels)."""
    detections: dict[int, ObjectView]
    """Detected objects by ground-truth instance id."""


class ScanRoom:
    """A generated room loaded for scanning: raycaster, reachable free space, camera height."""

    def __init__(self, spec: SceneSpec, catalog, config: ScanConfig, rng: np.random.Generator):
        self.spec = spec
        self.config = config
        self.world = World(spec, catalog)
        try:
            self.renderer = RaycastRenderer(self.world, config.camera)
            self.camera_height_m = float(rng.uniform(*config.viewpoint.camera_height_m))
            robot = RobotConfig(radius_m=config.robot_radius_m, camera_height_m=self.camera_height_m)
            free = RobotFreeSpace.of_world(self.world, robot)
            self.reachable = reachable_component(free.region, (spec.robot_start.x, spec.robot_start.y))
        except Exception:
            self.world.close()
            raise
        self.rays = pixel_rays(config.camera)
        """(H, W, 3) pixel rays with z = 1, camera frame."""

    @property
    def n_objects(self) -> int:
        return len(self.world.objects)

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> ScanRoom:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def reachable_component(region: shapely.Geometry, start_xy: tuple[float, float]) -> shapely.Geometry:
    """The part of a free region connected to ``start_xy`` (the largest part if none holds it)."""
    parts = list(region.geoms) if hasattr(region, "geoms") else [region]
    parts = [part for part in parts if part.area > 0]
    if not parts:
        raise ValueError("free region is empty")
    start = shapely.Point(start_xy)
    holding = [part for part in parts if part.buffer(1e-6).contains(start)]
    component = holding[0] if holding else max(parts, key=lambda part: part.area)
    shapely.prepare(component)
    return component


def sample_viewpoint(room: ScanRoom, target: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
    """``T_world_cam`` (4, 4) of a reachable robot pose looking at world point ``target`` (3,).

    The stand point is uniform in angle and in distance within the configured range around the
    target; heading and tilt aim at it with Gaussian jitter. None when no candidate stand point
    is reachable.
    """
    config = room.config.viewpoint
    target = np.asarray(target, dtype=np.float64)
    if target.shape != (3,):
        raise ValueError(f"target: expected (3,), got {target.shape}")
    angles = rng.uniform(-math.pi, math.pi, config.candidates)
    distances = rng.uniform(*config.distance_m, config.candidates)
    xy = target[:2] + distances[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    free = np.flatnonzero(shapely.contains_xy(room.reachable, xy[:, 0], xy[:, 1]))
    if free.size == 0:
        return None
    stand = xy[free[0]]
    offset = target[:2] - stand
    heading = math.atan2(offset[1], offset[0]) + math.radians(rng.normal(0.0, config.heading_jitter_deg))
    drop = room.camera_height_m - target[2]
    pitch = math.atan2(drop, float(np.hypot(*offset))) + math.radians(rng.normal(0.0, config.pitch_jitter_deg))
    pitch = float(np.clip(pitch, *np.radians(config.pitch_range_deg)))
    return camera_pose(np.array([stand[0], stand[1], room.camera_height_m]), heading, pitch)


def segment_view(room: ScanRoom, T_world_cam: np.ndarray, rng: np.random.Generator,
                 targets: Sequence[int] | None = None) -> SegmentedView:
    """Render, add depth noise, segment and back-project one view (see the module docstring).

    ``targets``: ground-truth instance ids whose detections are wanted (None: every object).
    """
    config = room.config
    view = room.renderer.render(T_world_cam, with_color=False)
    ids = view.instance_ids
    visible = visible_pixel_counts(ids, room.n_objects)
    wanted = np.arange(1, room.n_objects + 1) if targets is None else np.asarray(targets, dtype=np.int64)
    wanted = wanted[visible[wanted] > 0]
    visible_px = {int(i): int(visible[i]) for i in wanted}
    if wanted.size == 0:
        return SegmentedView(T_world_cam=T_world_cam, visible_px=visible_px, detections={})
    rows, cols = _window(ids, wanted, config, full=targets is None)
    ids_window = ids[rows, cols]
    depth = apply_depth_noise(view.depth_m[rows, cols], config.noise, rng)
    in_window = visible_pixel_counts(ids_window, room.n_objects)
    candidates = wanted[in_window[wanted] >= max(config.segmentation.min_visible_px, 1)]
    unoccluded = dict(zip(candidates.tolist(),
                          room.renderer.unoccluded_pixel_counts(T_world_cam, candidates).tolist(), strict=True))
    # Objects that are not wanted only need to pass through the segmenter: count them as unoccluded.
    others = np.flatnonzero(in_window)
    unoccluded.update({int(i): int(in_window[i]) for i in others if i > 0 and int(i) not in unoccluded})
    segmentation = simulate_segmentation(ids_window, room.world.categories, unoccluded, CONFUSABLE,
                                         config.segmentation, rng)
    rays = room.rays[rows, cols]
    detections = {}
    wanted_set = set(wanted.tolist())
    for record in segmentation.labels:
        instance_id = segmentation.detected_instances[record.label]
        if instance_id not in wanted_set:
            continue
        mask = segmentation.instance_mask == record.label
        valid = mask & (depth > 0)
        points_cam = rays[valid] * depth[valid][:, None]
        points = points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        detections[instance_id] = ObjectView(points=points.astype(np.float32), category=record.category,
                                             score=record.score, mask_px=int(np.count_nonzero(mask)))
    return SegmentedView(T_world_cam=T_world_cam, visible_px=visible_px, detections=detections)


def _window(ids: np.ndarray, wanted: np.ndarray, config: ScanConfig, full: bool) -> tuple[slice, slice]:
    """Row and column slices of the image window holding every wanted object's pixels.

    The margin exceeds the mask erosion plus six standard deviations of the lateral depth
    shift, so the wanted objects' noise and erosion are those of the whole image.
    """
    height, width = ids.shape
    if full:
        return slice(0, height), slice(0, width)
    present = ids == wanted[0] if len(wanted) == 1 else np.isin(ids, wanted)
    rows = np.flatnonzero(present.any(axis=1))
    cols = np.flatnonzero(present.any(axis=0))
    margin = config.segmentation.erosion_px + math.ceil(6 * config.noise.lateral_shift_std_px) + 1
    return (slice(max(rows[0] - margin, 0), min(rows[-1] + margin + 1, height)),
            slice(max(cols[0] - margin, 0), min(cols[-1] + margin + 1, width)))


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Mean point per occupied voxel of side ``voxel_m`` (as fusion keeps clouds), (M, 3) float32."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {points.shape}")
    if len(points) == 0 or voxel_m <= 0:
        return points.astype(np.float32)
    cells = np.floor(points / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    keys = cells[:, 0] + span[0] * (cells[:, 1] + span[1] * cells[:, 2])
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=points[:, axis], minlength=len(counts)) for axis in range(3)], 1)
    return (sums / counts[:, None]).astype(np.float32)


def cap_points(points: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``cap`` of ``points`` (N, 3), a uniform random subset without replacement."""
    if len(points) <= cap:
        return points
    return points[np.sort(rng.choice(len(points), cap, replace=False))]
