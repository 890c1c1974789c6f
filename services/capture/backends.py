"""The robot's body behind one interface: a camera plus a base (docs/architecture.md).

The capture service talks only to :class:`CaptureBackend`, which :func:`build_backend` makes from
the config's camera (:data:`CAMERAS`: ``sim``, ``realsense``, ``file``) and base (:data:`BASES`:
``sim``, ``none``), picked independently: the simulator is both at once (:class:`SimBackend`);
any other pair is a ``services.capture.rig.Rig``. A backend captures frames as a robot publishes
them (never ground truth) and executes planar moves, reporting honestly whether it got there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from common.messages import InstanceLabel, Odometry, RobotPose


@dataclass
class CapturedFrame:
    """One frame as it goes on the wire."""

    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) uint16 in ``depth_scale`` units, 0 = invalid."""
    depth_scale: float
    K: np.ndarray
    T_world_cam: np.ndarray
    instance_mask: np.ndarray | None = None
    """(H, W) int32 segmenter labels, arbitrary per frame."""
    labels: list[InstanceLabel] = field(default_factory=list)


@dataclass
class Move:
    """What a move did."""

    reached: bool
    pose: RobotPose
    detail: str = ""


class CaptureBackend(Protocol):
    """A camera on a mobile base."""

    @property
    def pose(self) -> RobotPose:
        """The base's planar pose now."""

    @property
    def camera_pitch(self) -> float:
        """Camera tilt, radians, positive looks down."""

    @property
    def camera_pose(self) -> np.ndarray:
        """``T_world_cam`` (4, 4) of the camera now."""

    @property
    def odometry(self) -> Odometry:
        """Distance and motion time since the backend started."""

    @property
    def exhausted(self) -> bool:
        """The camera has no more frames to give (a recording's end); a live camera never is."""

    def capture(self) -> CapturedFrame:
        """One frame from where the camera is now."""

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move:
        """Follow ``waypoints`` (N, 2), then face ``final_yaw``; stop before any collision."""

    def restore(self, pose: RobotPose, camera_pitch: float, views: int) -> None:
        """Resume at a checkpointed pose after a restart of the service, ``views`` views into the
        scan (a recording skips those it already gave)."""

    def stop(self) -> None:
        """Halt the base now (leave the robot safe)."""

    def close(self) -> None:
        """Release the hardware or simulator."""


@dataclass
class SimBackendConfig:
    """The simulated robot: which room, which renderer."""

    scene: str | None = None
    """SceneSpec JSON to load; None: generate a room from ``seed``."""
    seed: int = 0
    """Room seed when no scene is given; also seeds sensor noise."""
    split: str = "test"
    """Catalog split of generated rooms."""
    catalog: str | None = None
    """Catalog root (None: the default cache dir; built when missing)."""
    renderer: str = "pybullet"
    """Simulator renderer: pybullet (lit RGB) or raycast (faster)."""
    masks: bool = False
    """Publish the simulator's instance masks with each frame: ground truth through the
    segmentation error model (sim.segmentation), the ``oracle`` segmentation preset. Off, frames
    carry no masks, as a real camera's, and fusion asks the segmentation expert."""


class SimBackend:
    """The pybullet simulator as a robot (sim.Simulator behind the backend interface)."""

    def __init__(self, config: SimBackendConfig):
        from common.scene_spec import SceneSpec
        from sim.catalog import open_catalog
        from sim.rooms import generate_room
        from sim.simulator import SimConfig, Simulator

        catalog = open_catalog(Path(config.catalog) if config.catalog else None)
        spec = (SceneSpec.load(config.scene) if config.scene
                else generate_room(config.seed, catalog, split=config.split))
        self.simulator = Simulator(spec, catalog, SimConfig(renderer=config.renderer))
        self.simulator.reset(config.seed)
        self.masks = config.masks

    @property
    def pose(self) -> RobotPose:
        return self.simulator.robot_pose

    @property
    def camera_pitch(self) -> float:
        return self.simulator.camera_pitch

    @property
    def camera_pose(self) -> np.ndarray:
        return self.simulator.camera_pose

    @property
    def odometry(self) -> Odometry:
        return self.simulator.odometry

    @property
    def exhausted(self) -> bool:
        return False

    def capture(self) -> CapturedFrame:
        frame = self.simulator.render()
        if not self.masks:
            return CapturedFrame(color=frame.color, depth=frame.depth, depth_scale=frame.depth_scale, K=frame.K,
                                 T_world_cam=frame.T_world_cam)
        return CapturedFrame(color=frame.color, depth=frame.depth, depth_scale=frame.depth_scale, K=frame.K,
                             T_world_cam=frame.T_world_cam, instance_mask=frame.instance_mask,
                             labels=frame.labels)

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move:
        result = self.simulator.move(waypoints, final_yaw, camera_pitch)
        return Move(reached=result.reached, pose=result.pose, detail=result.detail)

    def restore(self, pose: RobotPose, camera_pitch: float, views: int) -> None:
        self.simulator.set_robot_pose(pose)
        self.simulator.move(np.zeros((0, 2)), None, camera_pitch)

    def stop(self) -> None:
        """The simulated base only moves inside ``move``; nothing is in motion between calls."""

    def close(self) -> None:
        self.simulator.close()


CAMERAS = ("sim", "realsense", "file")
"""Cameras by name: the simulator's, a RealSense D435i (services.capture.realsense), a recording
(services.capture.file_camera)."""
BASES = ("sim", "none")
"""Bases by name: the simulator's, or none (a hand-held camera, services.capture.rig.HandHeld)."""


def build_backend(camera: str, base: str, config) -> CaptureBackend:
    """The backend of ``camera`` on ``base``, configured from the capture config's sections."""
    if camera not in CAMERAS:
        raise ValueError(f"capture.camera: expected one of {', '.join(CAMERAS)}, got {camera!r}")
    if base not in BASES:
        raise ValueError(f"capture.base: expected one of {', '.join(BASES)}, got {base!r}")
    if "sim" in (camera, base):
        if (camera, base) != ("sim", "sim"):
            raise ValueError(f"capture: camera {camera!r} on base {base!r}: the simulator is camera and base "
                             "at once (camera sim needs base sim, and base sim camera sim)")
        return SimBackend(config.sim)
    from services.capture.rig import CameraMount, HandHeld, Rig

    if camera == "realsense":
        from services.capture.realsense import RealSenseCamera

        device = RealSenseCamera(config.realsense)
    else:
        from services.capture.file_camera import FileCamera

        device = FileCamera(config.file)
    try:
        return Rig(device, HandHeld(), CameraMount.load(config.mount) if config.mount else None)
    except BaseException:
        device.close()
        raise
