"""The robot's body behind one interface: a camera plus a base (docs/architecture.md).

The capture service talks only to :class:`CaptureBackend`, which :func:`build_backend` makes from
the config's camera (:data:`CAMERAS`: ``sim``, ``realsense``, ``file``) and base (:data:`BASES`:
``sim``, ``none``), picked independently: the simulator is both at once (:class:`SimBackend`);
any other pair is a ``services.capture.rig.Rig``. A backend captures frames as a robot publishes
them (never ground truth) and executes planar moves, reporting honestly whether it got there.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from common.messages import InstanceLabel, Odometry, RobotPose
from sim.odometry import OdometryModelConfig


@dataclass
class CapturedFrame:
    """One frame as it goes on the wire."""

    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) uint16 in ``depth_scale`` units, 0 = invalid."""
    depth_scale: float
    K: np.ndarray
    T_odom_cam: np.ndarray
    """Camera pose by the base's odometry (or the recording's own pose): the odometry frame."""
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
        """The base's planar pose now, by its odometry."""

    @property
    def camera_pitch(self) -> float:
        """Camera tilt, radians, positive looks down."""

    @property
    def camera_pose(self) -> np.ndarray:
        """``T_odom_cam`` (4, 4) of the camera now, by the base's odometry."""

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
    odometry: OdometryModelConfig = field(default_factory=OdometryModelConfig)
    """How the base's odometry errs (sim.odometry; ``model: perfect`` reports the true motion)."""
    truth_log: str = ""
    """Where the true camera pose of every frame is appended (JSON lines), for scoring only
    (report.json's ATE) and for a restarted capture's true pose; "": nowhere. Never published."""
    masks: bool = False
    """Publish the simulator's instance masks with each frame: ground truth through the
    segmentation error model (sim.segmentation), the ``oracle`` segmentation preset. Off, frames
    carry no masks, as a real camera's, and fusion asks the segmentation expert."""


def open_simulator(config: SimBackendConfig):
    """The ``sim.simulator.Simulator`` of ``config``'s room (its SceneSpec, or the room generated
    from its seed in its split), with its renderer, reset with its seed (sensor noise)."""
    from common.scene_spec import SceneSpec
    from sim.catalog import open_catalog
    from sim.rooms import generate_room
    from sim.simulator import SimConfig, Simulator

    catalog = open_catalog(Path(config.catalog) if config.catalog else None)
    spec = (SceneSpec.load(config.scene) if config.scene
            else generate_room(config.seed, catalog, split=config.split))
    simulator = Simulator(spec, catalog, SimConfig(renderer=config.renderer))
    simulator.reset(config.seed)
    return simulator


def append_truth(path: Path, T_odom_cam: np.ndarray, T_true_cam: np.ndarray, true_pose: RobotPose,
                 odom_pose: RobotPose, odom_distance_m: float, drift_state: dict | None = None) -> None:
    """Append one frame's truth to the truth log ``path`` (JSON lines, sim.trajectory_metrics reads
    them): its camera pose by odometry and in truth (4, 4), the base's true and odometry poses, the
    odometry's path length so far (metres) and, from the simulated base, its drift model's random
    state (a restarted capture's drift goes on from it). Scoring and resuming only: never published."""
    line = {"T_odom_cam": np.asarray(T_odom_cam).ravel().tolist(), "T_true_cam": np.asarray(T_true_cam).ravel().tolist(),
            "pose": [true_pose.x, true_pose.y, true_pose.yaw], "odom_pose": [odom_pose.x, odom_pose.y, odom_pose.yaw],
            "odom_distance_m": odom_distance_m, **({"drift_state": drift_state} if drift_state is not None else {})}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as stream:
        stream.write(json.dumps(line) + "\n")


class SimBackend:
    """The pybullet simulator as a robot (sim.Simulator behind the backend interface).

    The simulator holds the true pose and renders from it; the backend reports the pose its
    drifting odometry gives (sim.odometry) and drives the commanded path in that frame, as a real
    base does. The true camera pose of every frame goes to ``truth_log`` only, never on the wire.
    """

    def __init__(self, config: SimBackendConfig):
        from sim.odometry import DriftingOdometry

        self.simulator = open_simulator(config)
        self.masks = config.masks
        self.drift = DriftingOdometry(config.odometry, config.seed)
        self._odom_pose = self.simulator.robot_pose  # the start pose is known: both frames begin there
        self._odom_distance_m = 0.0
        self.truth_log = Path(config.truth_log) if config.truth_log else None

    @property
    def pose(self) -> RobotPose:
        return self._odom_pose

    @property
    def camera_pitch(self) -> float:
        return self.simulator.camera_pitch

    @property
    def camera_pose(self) -> np.ndarray:
        from sim.robot import robot_camera_pose

        return robot_camera_pose(self._odom_pose, self.simulator.camera_pitch, self.simulator.config.robot)

    @property
    def odometry(self) -> Odometry:
        return Odometry(distance_m=self._odom_distance_m, motion_s=self.simulator.odometry.motion_s)

    @property
    def exhausted(self) -> bool:
        return False

    def capture(self) -> CapturedFrame:
        frame = self.simulator.render()
        T_odom_cam = self.camera_pose
        if self.truth_log is not None:
            self._log_truth(T_odom_cam, frame.T_world_cam)
        if not self.masks:
            return CapturedFrame(color=frame.color, depth=frame.depth, depth_scale=frame.depth_scale, K=frame.K,
                                 T_odom_cam=T_odom_cam)
        return CapturedFrame(color=frame.color, depth=frame.depth, depth_scale=frame.depth_scale, K=frame.K,
                             T_odom_cam=T_odom_cam, instance_mask=frame.instance_mask, labels=frame.labels)

    def _log_truth(self, T_odom_cam: np.ndarray, T_true_cam: np.ndarray) -> None:
        append_truth(self.truth_log, T_odom_cam, T_true_cam, self.simulator.robot_pose, self._odom_pose,
                     self._odom_distance_m, self.drift.rng.bit_generator.state)

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move:
        from sim.odometry import advance, commanded_legs

        if self.drift.perfect:
            result = self.simulator.move(waypoints, final_yaw, camera_pitch)
            self._odom_pose, self._odom_distance_m = result.pose, self._odom_distance_m + result.distance_m
            return Move(reached=result.reached, pose=result.pose, detail=result.detail)
        self.simulator.move(np.zeros((0, 2)), None, camera_pitch)
        for leg in commanded_legs(self._odom_pose, waypoints, final_yaw):
            turn, distance, drift = self.drift.true_leg(leg)
            true = self.simulator.robot_pose
            end = advance(true, turn, distance, drift)
            if leg.distance == 0.0:
                self.simulator.move(np.zeros((0, 2)), end.yaw, None)
                self._odom_pose = advance(self._odom_pose, leg.turn, 0.0)
                continue
            result = self.simulator.move(np.array([[end.x, end.y]]), None, None)
            driven = result.distance_m / distance if distance > 0 else 1.0
            self._odom_pose = advance(self._odom_pose, leg.turn, leg.distance * driven)
            self._odom_distance_m += leg.distance * driven
            if not result.reached:
                return Move(reached=False, pose=self._odom_pose, detail=result.detail)
            self.simulator.set_robot_pose(RobotPose(x=result.pose.x, y=result.pose.y, yaw=end.yaw))
        return Move(reached=True, pose=self._odom_pose)

    def restore(self, pose: RobotPose, camera_pitch: float, views: int) -> None:
        """Resume where the simulated robot stopped: the truth log's last frame, when there is one —
        its true pose and the odometry pose the base read there, which a capture killed on the way
        to a goal has left behind the checkpointed one (a real base's odometry runs on: the robot is
        where it stopped, not at its last view) — else the checkpointed odometry pose (a restart
        without a log forgets the drift)."""
        true = pose
        if self.truth_log is not None and self.truth_log.exists():
            lines = self.truth_log.read_text().splitlines()
            if lines:
                last = json.loads(lines[-1])
                true = RobotPose(*last["pose"])
                pose = RobotPose(*last["odom_pose"])
                self._odom_distance_m = float(last["odom_distance_m"])
                if "drift_state" in last:  # the drift goes on as it would have, not from its first leg again
                    self.drift.rng.bit_generator.state = last["drift_state"]
        self._odom_pose = pose
        self.simulator.set_robot_pose(true)
        self.simulator.move(np.zeros((0, 2)), None, camera_pitch)

    def stop(self) -> None:
        """The simulated base only moves inside ``move``; nothing is in motion between calls."""

    def close(self) -> None:
        self.simulator.close()


CAMERAS = ("sim", "realsense", "file", "ros2")
"""Cameras by name: the simulator's, a RealSense D435i (services.capture.realsense), a recording
(services.capture.file_camera), realsense2_camera's topics through Zenoh (services.capture.ros2.camera)."""
BASES = ("sim", "none", "ros2", "nav2")
"""Bases by name: the simulator's, none (a hand-held camera, services.capture.rig.HandHeld), a
ROS 2 base driven by cmd_vel (services.capture.ros2.base), or one whose own Nav2 drives it
(services.capture.ros2.nav2), both through Zenoh."""


def build_backend(camera: str, base: str, config, session=None) -> CaptureBackend:
    """The backend of ``camera`` on ``base``, configured from the capture config's sections;
    ``session`` (the service's Zenoh session) reaches a ROS 2 camera or base."""
    if camera not in CAMERAS:
        raise ValueError(f"capture.camera: expected one of {', '.join(CAMERAS)}, got {camera!r}")
    if base not in BASES:
        raise ValueError(f"capture.base: expected one of {', '.join(BASES)}, got {base!r}")
    if "sim" in (camera, base):
        if (camera, base) != ("sim", "sim"):
            raise ValueError(f"capture: camera {camera!r} on base {base!r}: the simulator is camera and base "
                             "at once (camera sim needs base sim, and base sim camera sim)")
        return SimBackend(config.sim)
    if ("ros2" in (camera, base) or base == "nav2") and session is None:
        raise ValueError("capture: a ROS 2 camera or base needs the service's Zenoh session")
    if camera == "realsense" and base == "ros2" and config.ros2_base.obstacle_stop_m > 0:
        raise ValueError("capture: the realsense camera cannot feed depth while the ROS 2 base moves; set "
                         "ros2_base.obstacle_stop_m: 0 (no obstacle stop) or take the camera from ROS 2 (camera ros2)")
    from services.capture.rig import CameraMount, Rig

    mount = CameraMount.load(config.mount) if config.mount else None
    device = _camera(camera, config, session)
    try:
        body = _base(base, config, session, device, mount)
        return Rig(device, body, mount)
    except BaseException:
        device.close()
        raise


def _camera(name: str, config, session):
    if name == "realsense":
        from services.capture.realsense import RealSenseCamera

        return RealSenseCamera(config.realsense)
    if name == "ros2":
        from services.capture.ros2.camera import Ros2Camera

        return Ros2Camera(config.ros2_camera, session)
    from services.capture.file_camera import FileCamera

    return FileCamera(config.file)


def _base(name: str, config, session, camera, mount):
    """The base; a ROS 2 base's obstacle stop is fed every depth image of a ROS 2 camera, with the
    mount from the calibration file or, when there is none, from tf (base_link to the optical frame)."""
    from services.capture.rig import HandHeld

    if name == "none":
        return HandHeld()
    if name == "nav2":
        from services.capture.ros2.nav2 import Nav2Base

        return Nav2Base(config.nav2, session)  # Nav2's costmaps stop it before obstacles
    from services.capture.ros2.base import Ros2Base
    from services.capture.ros2.camera import Ros2Camera

    base = Ros2Base(config.ros2_base, session)
    if isinstance(camera, Ros2Camera):
        def feed(depth: np.ndarray, depth_scale: float, K: np.ndarray) -> None:
            try:
                T_base_cam = mount.T_base_cam if mount is not None else camera.lookup("base_link")
            except LookupError:
                return  # tf_static not in yet: no depth for the obstacle stop, which then refuses to drive
            base.observe_depth(depth, depth_scale, K, T_base_cam)

        camera.add_depth_listener(feed)
    return base
