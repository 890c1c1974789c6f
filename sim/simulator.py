"""The simulator: a room, a camera and a base behind one small interface (docs/architecture.md).

habitat-lab style: ``reset(seed)``, ``render()``, ``move(waypoints, final_yaw)``,
``close()`` and context-manager support, so the capture service can drive a real RealSense +
base, or a replay, through the same calls. A :class:`Simulator` owns a :class:`sim.world.World`,
a renderer picked by name from :data:`RENDERERS`, the Handa depth noise, the segmentation error
model and the disc robot. What it renders is what a robot would publish (colour, noisy uint16
depth, K, camera pose, the simulated segmenter's mask and labels); the ground-truth instance
ids ride along in :class:`SimFrame` for tests and training data only and must never be published.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from common.messages import InstanceLabel, Odometry, RobotPose
from common.scene_spec import SceneSpec, SpecObject
from sim.camera import CameraConfig
from sim.noise import DepthNoiseConfig, apply_depth_noise, depth_to_uint16
from sim.render import LightConfig, PybulletRenderer, RaycastRenderer, RenderedView
from sim.robot import MoveResult, RobotConfig, RobotFreeSpace, follow_path, robot_camera_pose
from sim.segmentation import CONFUSABLE, SegmentationErrorConfig, simulate_segmentation, visible_pixel_counts
from sim.world import World, WorldConfig

if TYPE_CHECKING:
    from common.catalog import Catalog

RENDERERS: dict[str, type[PybulletRenderer] | type[RaycastRenderer]] = {
    "pybullet": PybulletRenderer,
    "raycast": RaycastRenderer,
}
"""Renderer backends by name: ``pybullet`` (TinyRenderer: lit RGB, depth and ids in one pass;
the default, for frames that look like a camera's) and ``raycast`` (Open3D: depth and ids with
normal-shaded category colour, several times faster; for long runs where RGB is not looked at)."""


@dataclass
class SimConfig:
    """Everything a simulator run is configured by."""

    renderer: str = "pybullet"
    """Backend of :meth:`Simulator.render`, a key of :data:`RENDERERS`."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Intrinsics (D435i colour-aligned at 640x480 by default)."""
    depth_scale: float = 0.001
    """Metres per unit of the uint16 depth (0.001: millimetres)."""
    noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    """Depth noise (Handa et al. 2014) and range limits."""
    segmentation: SegmentationErrorConfig = field(default_factory=SegmentationErrorConfig)
    """The simulated segmenter's error model."""
    robot: RobotConfig = field(default_factory=RobotConfig)
    """The disc base and its camera mount."""
    world: WorldConfig = field(default_factory=WorldConfig)
    """Walls, floor and colours."""
    light: LightConfig = field(default_factory=LightConfig)
    """Lighting of the colour image."""

    def __post_init__(self) -> None:
        if self.renderer not in RENDERERS:
            raise ValueError(f"SimConfig.renderer: expected one of {sorted(RENDERERS)}, got {self.renderer!r}")
        if self.depth_scale <= 0:
            raise ValueError(f"SimConfig.depth_scale: must be > 0, got {self.depth_scale}")


@dataclass
class SimFrame:
    """One rendered RGB-D frame with the simulated segmentation, as a robot would publish it."""

    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) uint16 depth along the optical axis in ``depth_scale`` units, noisy; 0 = invalid."""
    depth_scale: float
    """Metres per depth unit."""
    K: np.ndarray
    """(3, 3) intrinsics."""
    T_world_cam: np.ndarray
    """(4, 4) camera pose, OpenCV axes."""
    instance_mask: np.ndarray
    """(H, W) int32 segmenter labels after the error model, 0 = none; arbitrary per frame."""
    labels: list[InstanceLabel]
    """Category and score of every label in ``instance_mask``."""
    gt_instance_ids: np.ndarray
    """(H, W) int32 ground-truth instance ids (see :meth:`Simulator.gt_object`). Tests and
    training data only: never publish."""
    gt_label_instances: dict[int, int]
    """Segmenter label -> ground-truth instance id. Tests and training data only."""


class Simulator:
    """A simulated robot in a room: render frames, move along paths, report odometry."""

    def __init__(self, spec: SceneSpec, catalog: Catalog | None = None,
                 config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.world = World(spec, catalog, self.config.world)
        try:
            self._raycaster = RaycastRenderer(self.world, self.config.camera, self.config.light)
            self._renderer = (self._raycaster if self.config.renderer == "raycast" else
                              RENDERERS[self.config.renderer](self.world, self.config.camera, self.config.light))
            self.free_space = RobotFreeSpace.of_world(self.world, self.config.robot)
            self.reset(0)
        except Exception:
            self.world.close()
            raise

    def reset(self, seed: int = 0) -> None:
        """Robot back to the SceneSpec's start, odometry to zero, noise and segmenter reseeded.

        Raises ValueError when the start pose collides (a room the robot cannot stand in).
        """
        start = self.world.spec.robot_start
        if not self.free_space.is_free(np.array([[start.x, start.y]]))[0]:
            raise ValueError(f"SceneSpec {self.world.spec.name}: robot_start ({start.x}, {start.y}) "
                             f"collides with {self.free_space.obstruction((start.x, start.y))}")
        self._pose = RobotPose(x=start.x, y=start.y, yaw=start.yaw)
        self._pitch = math.radians(self.config.robot.camera_pitch_deg)
        self._odometry = Odometry(distance_m=0.0, motion_s=0.0)
        noise_seed, segmentation_seed = np.random.SeedSequence(seed).spawn(2)
        self._noise_rng = np.random.default_rng(noise_seed)
        self._segmentation_rng = np.random.default_rng(segmentation_seed)

    @property
    def robot_pose(self) -> RobotPose:
        """The base's planar pose."""
        return RobotPose(x=self._pose.x, y=self._pose.y, yaw=self._pose.yaw)

    @property
    def camera_pitch(self) -> float:
        """Camera tilt below the horizon, radians."""
        return self._pitch

    @property
    def camera_pose(self) -> np.ndarray:
        """``T_world_cam`` (4, 4) of the camera now."""
        return robot_camera_pose(self._pose, self._pitch, self.config.robot)

    @property
    def odometry(self) -> Odometry:
        """Distance driven and motion time since the last reset."""
        return Odometry(distance_m=self._odometry.distance_m, motion_s=self._odometry.motion_s)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of every frame."""
        return self.config.camera.K

    def gt_object(self, instance_id: int) -> SpecObject:
        """The SceneSpec object behind a ground-truth instance id (1..N)."""
        if not 1 <= instance_id <= len(self.world.objects):
            raise KeyError(instance_id)
        return self.world.spec.objects[instance_id - 1]

    def render(self) -> SimFrame:
        """A frame from the current camera pose: noisy depth, colour and simulated segmentation."""
        T_world_cam = self.camera_pose
        view, depth = self.render_rgbd(T_world_cam)
        visible = visible_pixel_counts(view.instance_ids, len(self.world.objects))
        candidates = np.flatnonzero(visible >= max(self.config.segmentation.min_visible_px, 1))
        candidates = candidates[candidates > 0]
        unoccluded = dict(zip(candidates.tolist(),
                              self._raycaster.unoccluded_pixel_counts(T_world_cam, candidates).tolist(),
                              strict=True))
        segmentation = simulate_segmentation(view.instance_ids, self.world.categories, unoccluded,
                                             CONFUSABLE, self.config.segmentation, self._segmentation_rng)
        return SimFrame(color=view.color, depth=depth,
                        depth_scale=self.config.depth_scale, K=self.K, T_world_cam=T_world_cam,
                        instance_mask=segmentation.instance_mask, labels=segmentation.labels,
                        gt_instance_ids=view.instance_ids, gt_label_instances=segmentation.detected_instances)

    def render_rgbd(self, T_world_cam: np.ndarray) -> tuple[RenderedView, np.ndarray]:
        """What the RGB-D camera alone gives from ``T_world_cam`` (4, 4): the renderer's view (its
        colour is the frame's) and the noisy depth (H, W) uint16 in ``depth_scale`` units, 0 =
        invalid. No segmentation: a camera driver (the ROS 2 robot) skips its cost."""
        view = self.render_view(T_world_cam)
        depth_m = apply_depth_noise(view.depth_m, self.config.noise, self._noise_rng)
        return view, depth_to_uint16(depth_m, self.config.depth_scale)

    def render_view(self, T_world_cam: np.ndarray) -> RenderedView:
        """The configured renderer's noiseless colour, depth (m) and instance ids from any pose."""
        return self._renderer.render(T_world_cam)

    def render_depth_ids(self, T_world_cam: np.ndarray) -> RenderedView:
        """Noiseless depth (m) and ground-truth instance ids from any pose, by raycasting, no colour.

        The fast path for training-data generation; add noise with :func:`sim.noise.apply_depth_noise`.
        """
        return self._raycaster.render(T_world_cam, with_color=False)

    def set_robot_pose(self, pose: RobotPose) -> None:
        """Put the robot at ``pose`` without driving there (no odometry); ValueError if it collides."""
        if not self.free_space.is_free(np.array([[pose.x, pose.y]]))[0]:
            raise ValueError(f"robot pose ({pose.x}, {pose.y}) collides with "
                             f"{self.free_space.obstruction((pose.x, pose.y))}")
        self._pose = RobotPose(x=pose.x, y=pose.y, yaw=pose.yaw)

    def move(self, waypoints: np.ndarray, final_yaw: float | None = None,
             camera_pitch: float | None = None) -> MoveResult:
        """Follow ``waypoints`` (N, 2) world x, y (m), then turn to ``final_yaw`` (rad, None: keep).

        ``camera_pitch`` (rad, positive looks down) sets the mount's tilt first. A collision stops
        the robot before it and the result says so; odometry counts what was really driven.
        """
        if camera_pitch is not None:
            limit = math.radians(self.config.robot.max_camera_pitch_deg)
            if not -limit <= camera_pitch <= limit:
                raise ValueError(f"camera_pitch: expected within ±{limit:.3f} rad, got {camera_pitch}")
            self._pitch = float(camera_pitch)
        result = follow_path(self._pose, waypoints, final_yaw, self.free_space, self.config.robot)
        self._pose = result.pose
        self._odometry = Odometry(distance_m=self._odometry.distance_m + result.distance_m,
                                  motion_s=self._odometry.motion_s + result.motion_s)
        return result

    def close(self) -> None:
        """Release the pybullet client (idempotent)."""
        self.world.close()

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
