"""Segmentation frames: rendered RGB-D views of train rooms with their true instances (issue 14).

The segmentation network (:mod:`services.segmentation.net`) learns instance masks from RGB-D at
its input size, so frames are rendered straight at that size (the D435i's intrinsics scaled,
:meth:`sim.camera.CameraConfig.resized`) from stand points the robot could take
(:func:`sim.datasets.views.sample_viewpoint`), looking at an object of the room or at a random
floor point. The depth gets the simulator's Handa noise; the colour comes from either renderer
(``pybullet_fraction`` of the frames from the lit TinyRenderer the demo uses, the rest from the
raycaster's shaded colour the evaluation uses), so the network serves both. Instances are the
renderer's ground truth, numbered 1..k per frame in order of first appearance.

A shard holds, for its S frames at H x W:

- ``color`` (S, H, W, 3) uint8 RGB; ``depth`` (S, H, W) uint16 millimetres, 0 = invalid;
- ``instance`` (S, H, W) uint8, 0 = floor, walls or nothing, else the frame's instance number;
- ``instance_category`` (S, MAX_INSTANCES) int8: category index (manifest ``categories``) of
  instance number i + 1, -1 past the frame's last instance;
- ``K`` (S, 3, 3) and ``T_world_cam`` (S, 4, 4) float32; ``room_seed`` (S,) int64;
  ``renderer`` (S,) int8 (0 raycast, 1 pybullet).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from common.catalog import CATEGORIES
from sim.camera import CameraConfig
from sim.datasets.pose import generated_rooms
from sim.datasets.views import ScanConfig, ScanRoom, sample_viewpoint
from sim.model_geometry import ModelGeometry
from sim.noise import apply_depth_noise, depth_to_uint16
from sim.render import PybulletRenderer

MAX_INSTANCES = 64
"""Most instances one frame records (rooms hold far fewer objects)."""
RENDERER_CODES = {"raycast": 0, "pybullet": 1}


@dataclass(frozen=True)
class SegmentationDatasetConfig:
    """How segmentation frames are rendered."""

    width: int = 160
    """Frame width, pixels (the network's input width)."""
    height: int = 120
    """Frame height, pixels."""
    scan: ScanConfig = field(default_factory=ScanConfig)
    """Sensor noise and viewpoints (its camera is resized to width x height)."""
    frames_per_room: int = 64
    """Frames rendered in one room before the next is generated."""
    object_target_fraction: float = 0.8
    """Share of frames aimed at an object's centre; the rest look at a random floor point."""
    pybullet_fraction: float = 0.5
    """Share of frames coloured by the lit TinyRenderer rather than the raycaster."""


def frame_camera(config: SegmentationDatasetConfig) -> CameraConfig:
    """The D435i's intrinsics at the frames' size."""
    return config.scan.camera.resized(config.width, config.height)


class FrameSampler:
    """Draws segmentation frames from the rooms of one shard's random stream."""

    def __init__(self, catalog, split: str, config: SegmentationDatasetConfig, rng: np.random.Generator):
        self.catalog, self.split, self.config, self.rng = catalog, split, config, rng
        self.geometry = ModelGeometry(catalog)
        self.scan = ScanConfig(camera=frame_camera(config), noise=config.scan.noise,
                               segmentation=config.scan.segmentation, viewpoint=config.scan.viewpoint,
                               robot_radius_m=config.scan.robot_radius_m)

    def frames(self) -> Iterator[dict[str, np.ndarray | int]]:
        """An endless stream of frames (dicts of per-frame fields)."""
        for seed, spec in generated_rooms(self.rng, self.catalog, self.split, self.geometry):
            with ScanRoom(spec, self.catalog, self.scan, self.rng) as room:
                lit = PybulletRenderer(room.world, self.scan.camera)
                for _ in range(self.config.frames_per_room):
                    frame = self._frame(room, lit, seed)
                    if frame is not None:
                        yield frame

    def _target(self, room: ScanRoom) -> np.ndarray:
        if room.n_objects and self.rng.random() < self.config.object_target_fraction:
            obj = room.spec.objects[int(self.rng.integers(room.n_objects))]
            return np.asarray(obj.translation, dtype=np.float64)
        x0, y0, x1, y1 = room.reachable.bounds
        return np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1), 0.0])

    def _frame(self, room: ScanRoom, lit: PybulletRenderer, seed: int) -> dict[str, np.ndarray | int] | None:
        pose = sample_viewpoint(room, self._target(room), self.rng)
        if pose is None:
            return None
        use_lit = bool(self.rng.random() < self.config.pybullet_fraction)
        view = lit.render(pose) if use_lit else room.renderer.render(pose, with_color=True)
        depth = depth_to_uint16(apply_depth_noise(view.depth_m, self.scan.noise, self.rng), 0.001)
        instance, categories = number_instances(view.instance_ids, room.world.categories)
        return {"color": view.color, "depth": depth, "instance": instance, "instance_category": categories,
                "K": self.scan.camera.K, "T_world_cam": pose, "room_seed": seed,
                "renderer": RENDERER_CODES["pybullet" if use_lit else "raycast"]}


def number_instances(instance_ids: np.ndarray, categories: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The frame's instances numbered 1..k in order of first appearance (row-major), and their
    category indices (MAX_INSTANCES,), -1 past k; ``categories[i]`` names instance id i."""
    present, first = np.unique(instance_ids.ravel(), return_index=True)
    present = present[np.argsort(first)]
    present = present[present > 0][:MAX_INSTANCES]
    lookup = np.zeros(int(instance_ids.max()) + 1, dtype=np.uint8)
    lookup[present] = np.arange(1, len(present) + 1)
    table = np.full(MAX_INSTANCES, -1, dtype=np.int8)
    table[:len(present)] = [CATEGORIES.index(categories[i]) for i in present]
    return lookup[instance_ids], table


def make_segmentation_shard(catalog, split: str, config: SegmentationDatasetConfig
                            ) -> Callable[..., dict[str, np.ndarray]]:
    """The shard maker (see :func:`sim.datasets.shards.build_sharded`) of a segmentation dataset."""

    def make(index: int, size: int, rng: np.random.Generator, advance: Callable[[int], None]) -> dict[str, np.ndarray]:
        frames = []
        for frame in FrameSampler(catalog, split, config, rng).frames():
            frames.append(frame)
            advance(len(frames))
            if len(frames) == size:
                break
        return {name: np.stack([np.asarray(f[name]) for f in frames]).astype(dtype)
                for name, dtype in (("color", np.uint8), ("depth", np.uint16), ("instance", np.uint8),
                                    ("instance_category", np.int8), ("K", np.float32),
                                    ("T_world_cam", np.float32), ("room_seed", np.int64), ("renderer", np.int8))}

    return make
