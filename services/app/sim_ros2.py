"""``recompose sim ros2``: the simulator as a ROS 2 robot behind zenoh-bridge-ros2dds (docs/ros2.md).

A real robot gives capture's ROS 2 camera and base (services.capture.ros2) nothing but ROS 2
messages; :class:`SimRos2Robot` gives them the same, from a simulated room, on the keys and in the
CDR a zenoh-bridge-ros2dds would route: it takes ``geometry_msgs/Twist`` on ``cmd_vel``, drives the
simulated base by it (:class:`DriftingDrive`: its true pose in the room, and the wheel odometry it
reports, erring as sim.odometry's model), publishes ``nav_msgs/Odometry`` on ``odom`` and
``odom -> base_link`` on ``tf`` at ``odom_hz``, and the camera as realsense2_camera does (colour
rgb8, depth aligned to it 16UC1 in mm, both with the same stamp, a CameraInfo each) at
``camera_hz`` or as fast as the renderer can, plus the mount ``base_link -> camera_link ->
camera_color_optical_frame`` once on ``tf_static`` (an advanced publisher with a cache, as the
bridge publishes a TRANSIENT_LOCAL topic). A command older than ``cmd_vel_timeout_s`` stops the
base, as diff_drive_controller's ``cmd_vel_timeout`` does. The topics and frames are the defaults
of ``Ros2CameraConfig`` and ``Ros2BaseConfig``, so capture's default config reads them.

Ground truth (instance masks and ids, the true pose) is never published. The true camera pose of
every frame goes to ``truth_log`` only (services.capture.backends.append_truth), for the report's
ATE. The odometry frame starts at the room's start pose, in room coordinates, as the plain
simulated backend's does, so a scan's recomposition is scored against the room without alignment.

:class:`RobotProcess` runs it as a child of a scan's runner (``recompose demo --robot-bridge ros2``).
"""

from __future__ import annotations

import logging
import math
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh
import zenoh.ext

from common.config import TransportConfig
from common.geometry import make_pose, yaw_matrix
from common.logs import event
from common.messages import RobotPose
from common.transport import zenoh_config
from services.capture.backends import SimBackendConfig, append_truth, open_simulator
from services.capture.ros2.base import Ros2BaseConfig
from services.capture.ros2.camera import Ros2CameraConfig
from services.capture.ros2.messages import (
    Intrinsics,
    OdometrySample,
    RosMessageError,
    StampedTransform,
    decode_twist,
    encode_camera_info,
    encode_image,
    encode_odometry,
    encode_tf,
    ros_key,
)
from sim.odometry import DriftingOdometry, Leg, advance
from sim.robot import RobotFreeSpace, robot_camera_pose

log = logging.getLogger(__name__)

CAMERA = Ros2CameraConfig()
"""The camera topics and frames capture reads by default (what this robot publishes)."""
BASE = Ros2BaseConfig()
"""The base topics capture uses by default."""
BASE_FRAME = "base_link"
"""The base frame (the odometry's child, the mount's parent; capture's obstacle stop looks it up)."""
CAMERA_LINK = "camera_link"
"""realsense2_camera's body frame (x forward, y left, z up) on the mount."""
OPTICAL_IN_LINK = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
"""``camera_link -> camera_color_optical_frame`` as realsense2_camera publishes it: optical z
(forward) is the link's x, optical x (right) its -y, optical y (down) its -z."""


@dataclass
class SimRos2RobotConfig:
    """The simulated room, and the robot's topics and rates."""

    sim: SimBackendConfig = field(default_factory=SimBackendConfig)
    """The room, renderer, odometry model and truth log (``masks`` must stay off: a robot has none)."""
    namespace: str = ""
    """The bridge's namespace every key is under ("" or "/": none)."""
    odom_hz: float = 50.0
    """Rate of odometry and of ``odom -> base_link`` on tf, Hz."""
    camera_hz: float = 5.0
    """Target camera rate, Hz (it runs slower when the renderer cannot keep up)."""
    cmd_vel_timeout_s: float = 0.5
    """The base stops when the last Twist is older than this, seconds (diff_drive_controller's default)."""

    def __post_init__(self) -> None:
        from sim.simulator import RENDERERS

        if self.sim.renderer not in RENDERERS:
            raise ValueError(f"sim ros2 renderer: expected one of {', '.join(RENDERERS)}, got {self.sim.renderer!r}")
        if self.sim.masks:
            raise ValueError("sim ros2: a ROS 2 robot publishes no instance masks (sim.masks must be false)")
        for name in ("odom_hz", "camera_hz", "cmd_vel_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"sim ros2 {name}: expected a finite number > 0, got {value}")
        ros_key(self.namespace, BASE.odom_topic)  # a namespace that is no ROS name fails here, not later


# ---------------------------------------------------------------- the base's motion


class DriftingDrive:
    """A differential-drive base moved by velocity commands: its true pose, and its wheel odometry's.

    The base's controller holds the commanded (v, w) by its wheel encoders, so the odometry pose
    integrates the command; the true motion differs as sim.odometry's leg model says. That model is
    linear in a leg, so the truth behind one unit leg (1 rad, 1 m) gives the true turn per commanded
    radian, the true distance per commanded metre and the heading drift per commanded metre: the
    systematic errors of the run and, drawn afresh each time the base starts from rest, one
    motion's random errors (a leg's, as the simulated base's moves have them). A step whose true
    motion would hit something is not taken (the base stands, its odometry too, as against a bumper).
    """

    def __init__(self, drift: DriftingOdometry, start: RobotPose, free_space: RobotFreeSpace):
        self.drift, self.free_space = drift, free_space
        self.true_pose = self.odom_pose = start
        self.distance_m = 0.0
        """Path length by the odometry, metres."""
        self._errors = (1.0, 1.0, 0.0)
        self._moving = False

    def step(self, linear_mps: float, angular_rps: float, dt_s: float) -> bool:
        """Drive ``dt_s`` seconds at (``linear_mps`` forward, ``angular_rps`` about +z), midpoint
        heading; False when the true motion was blocked (nothing moved)."""
        if not (math.isfinite(linear_mps) and math.isfinite(angular_rps) and math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"drive step: expected finite velocities and dt >= 0, got {linear_mps}, {angular_rps}, "
                             f"{dt_s}")
        if linear_mps == 0.0 and angular_rps == 0.0:
            self._moving = False
            return True
        if not self._moving:
            self._errors = self.drift.true_leg(Leg(turn=1.0, distance=1.0))
            self._moving = True
        turn_per_rad, distance_per_m, drift_per_m = self._errors
        distance, turn = linear_mps * dt_s, angular_rps * dt_s
        true = advance(self.true_pose, 0.0, distance * distance_per_m, turn * turn_per_rad + distance * drift_per_m)
        if distance != 0.0 and not self.free_space.is_free(np.array([[true.x, true.y]]))[0]:
            return False
        self.true_pose = true
        self.odom_pose = advance(self.odom_pose, 0.0, distance, turn)
        self.distance_m += abs(distance)
        return True


# ---------------------------------------------------------------- the robot on Zenoh


def mount_transforms(T_base_cam: np.ndarray) -> list[StampedTransform]:
    """tf_static of a camera whose optical frame sits at ``T_base_cam`` (4, 4) in the base frame:
    ``base_link -> camera_link`` (the robot's description) and ``camera_link -> optical`` (the driver's)."""
    T_base_link = np.asarray(T_base_cam, dtype=np.float64) @ np.linalg.inv(OPTICAL_IN_LINK)
    return [StampedTransform(BASE_FRAME, CAMERA_LINK, T_base_link, 0.0),
            StampedTransform(CAMERA_LINK, CAMERA.optical_frame, OPTICAL_IN_LINK.copy(), 0.0)]


def depth_info_topic() -> str:
    """The aligned depth's CameraInfo topic: beside its image, as realsense2_camera names it."""
    return CAMERA.depth_topic.rsplit("/", 1)[0] + "/camera_info"


class SimRos2Robot:
    """The simulator as a ROS 2 robot on Zenoh (see the module doc): ``start`` it, ``close`` it.

    It opens its own session from ``transport`` (timestamping on, as the bridge has it: the
    tf_static cache needs it) and owns the simulator. Two threads: the base (odometry and tf at
    ``odom_hz``) and the camera (render, encode, publish).
    """

    def __init__(self, config: SimRos2RobotConfig, transport: TransportConfig):
        self.config = config
        self.simulator = open_simulator(config.sim)
        try:
            self.drive = DriftingDrive(DriftingOdometry(config.sim.odometry, config.sim.seed),
                                       self.simulator.robot_pose, self.simulator.free_space)
            self.truth_log = Path(config.sim.truth_log) if config.sim.truth_log else None
            self.pitch = self.simulator.camera_pitch
            self.T_base_cam = robot_camera_pose(RobotPose(), self.pitch, self.simulator.config.robot)
            zenoh_conf = zenoh_config(transport)
            zenoh_conf.insert_json5("timestamping/enabled", "true")
            self.session = zenoh.open(zenoh_conf)
        except BaseException:
            self.simulator.close()
            raise
        self._lock = threading.Lock()
        self._command = (0.0, 0.0)
        self._command_s = -math.inf
        self._state: tuple[float, RobotPose, RobotPose, float] | None = None
        """(stamp s, true pose, odometry pose, odometry distance m) of the last base tick (None before the first)."""
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self.rejected = 0
        """cmd_vel payloads that did not decode."""
        self.blocked = 0
        """Base ticks whose motion was blocked (a contact)."""
        self.frames = 0
        self.odometry_ticks = 0
        self._started_s = time.monotonic()
        key = lambda topic: ros_key(config.namespace, topic)  # noqa: E731
        self.keys = {"cmd_vel": key(BASE.cmd_vel_topic), "odom": key(BASE.odom_topic), "tf": key(CAMERA.tf_topic),
                     "tf_static": key(CAMERA.tf_static_topic), "color": key(CAMERA.color_topic),
                     "depth": key(CAMERA.depth_topic), "color_info": key(CAMERA.camera_info_topic),
                     "depth_info": key(depth_info_topic())}
        """Every key this robot uses, by role."""
        self._declared: list = []
        try:
            large = {"congestion_control": zenoh.CongestionControl.BLOCK}
            self._publishers = {role: self._declare(self.session.declare_publisher(self.keys[role], **extra))
                                for role, extra in (("odom", {}), ("tf", {}), ("color", large), ("depth", large),
                                                    ("color_info", {}), ("depth_info", {}))}
            self._static = self._declare(zenoh.ext.declare_advanced_publisher(
                self.session, self.keys["tf_static"], cache=zenoh.ext.CacheConfig(max_samples=1)))
            self._declare(self.session.declare_subscriber(self.keys["cmd_vel"], self._on_cmd_vel))
        except BaseException:
            self.close()
            raise

    def _declare(self, entity):
        self._declared.append(entity)
        return entity

    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: decode the Twist (bounded) and keep it; nothing else."""
        try:
            command = decode_twist(sample.payload.to_bytes())
        except RosMessageError as exc:
            with self._lock:
                self.rejected += 1
                if self.rejected in (1, 10, 100) or self.rejected % 1000 == 0:
                    event(log, logging.WARNING, "cmd_vel rejected", key=self.keys["cmd_vel"], count=self.rejected,
                          error=str(exc))
            return
        with self._lock:
            self._command, self._command_s = command, time.monotonic()

    def start(self) -> SimRos2Robot:
        """Publish the mount on tf_static, then run the base and camera threads."""
        self._static.put(encode_tf(mount_transforms(self.T_base_cam)))
        self._started_s = time.monotonic()
        for name, loop in (("base", self._base_loop), ("camera", self._camera_loop)):
            thread = threading.Thread(target=loop, name=f"sim-ros2-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def _base_loop(self) -> None:
        period = 1.0 / self.config.odom_hz
        last = tick = time.monotonic()
        while not self._stopping.wait(max(0.0, tick - time.monotonic())):
            now = time.monotonic()
            with self._lock:
                fresh = now - self._command_s <= self.config.cmd_vel_timeout_s
                linear, angular = self._command if fresh else (0.0, 0.0)
            if not self.drive.step(linear, angular, now - last):
                linear = angular = 0.0
                self.blocked += 1
                if self.blocked in (1, 10, 100) or self.blocked % 1000 == 0:
                    true = self.drive.true_pose
                    event(log, logging.WARNING, "the base is blocked: it stands still", count=self.blocked,
                          by=self.simulator.free_space.obstruction((true.x, true.y)))
            else:
                self.simulator.set_robot_pose(self.drive.true_pose)
            last, stamp = now, time.time()
            odom = self.drive.odom_pose
            self._publishers["odom"].put(encode_odometry(OdometrySample(
                pose=odom, stamp_s=stamp, frame_id=CAMERA.world_frame, child_frame_id=BASE_FRAME,
                linear_mps=linear, angular_rps=angular)))
            T_odom_base = make_pose(yaw_matrix(odom.yaw), np.array([odom.x, odom.y, 0.0]))
            self._publishers["tf"].put(encode_tf([StampedTransform(CAMERA.world_frame, BASE_FRAME, T_odom_base,
                                                                   stamp)]))
            with self._lock:  # published first: the camera's frame at this stamp finds its tf
                self._state = (stamp, self.drive.true_pose, odom, self.drive.distance_m)
            self.odometry_ticks += 1
            tick = max(tick + period, time.monotonic() - period)

    def _camera_loop(self) -> None:
        period = 1.0 / self.config.camera_hz
        camera = self.simulator.config.camera
        robot = self.simulator.config.robot
        optical = CAMERA.optical_frame
        tick = time.monotonic()
        while not self._stopping.wait(max(0.0, tick - time.monotonic())):
            tick = max(tick + period, time.monotonic())
            with self._lock:
                state = self._state
            if state is None:
                continue  # no tf yet for a frame's stamp
            stamp, true, odom, distance_m = state
            T_true_cam = robot_camera_pose(true, self.pitch, robot)
            view, depth = self.simulator.render_rgbd(T_true_cam)
            info = encode_camera_info(Intrinsics(K=self.simulator.K, width=camera.width, height=camera.height,
                                                 stamp_s=stamp, frame_id=optical))
            self._publishers["color_info"].put(info)
            self._publishers["depth_info"].put(info)
            self._publishers["color"].put(encode_image(view.color, "rgb8", stamp, optical))
            self._publishers["depth"].put(encode_image(depth, "16UC1", stamp, optical))
            if self.truth_log is not None:
                append_truth(self.truth_log, robot_camera_pose(odom, self.pitch, robot), T_true_cam, true, odom,
                             distance_m)
            self.frames += 1

    def stats(self) -> dict[str, float | int]:
        """What it did since ``start``: frames and odometry messages, their rates (Hz), rejected
        commands and blocked ticks."""
        elapsed = max(time.monotonic() - self._started_s, 1e-9)
        return {"frames": self.frames, "camera_hz": self.frames / elapsed, "odometry": self.odometry_ticks,
                "odom_hz": self.odometry_ticks / elapsed, "rejected_cmd_vel": self.rejected,
                "blocked_ticks": self.blocked, "elapsed_s": elapsed}

    def close(self) -> None:
        """Stop the threads (the base then stands: nothing integrates any more), undeclare, close
        the session and the simulator."""
        self._stopping.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
        self._declared.clear()
        if hasattr(self, "session"):
            self.session.close()
        self.simulator.close()

    def __enter__(self) -> SimRos2Robot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- as a scan runner's child


class RobotProcess:
    """``recompose sim ros2`` as a child process of a scan's runner, connected to its router.

    :meth:`start` (a ``Stack``'s ``on_router`` hook: called before any service starts) spawns it
    and waits until its odometry and camera are on the bus, so that capture's ROS 2 base and
    camera find them at once; it raises ``StackError`` with the log's tail when the robot exits or
    stays silent. :meth:`check` raises the same once the robot has died; :meth:`close` stops it
    (SIGTERM, then SIGKILL after a grace period). The child dies with the runner (PR_SET_PDEATHSIG).
    """

    def __init__(self, arguments: list[str], namespace: str, log_path: Path, ready_timeout_s: float = 120.0):
        self.arguments, self.namespace = list(arguments), namespace
        self.log_path, self.ready_timeout_s = Path(log_path), ready_timeout_s
        self.process: subprocess.Popen | None = None

    def start(self, router) -> None:
        """Spawn the robot on ``router`` (an ``EmbeddedRouter``) and wait for its first odometry and frame."""
        from services.app.launcher import StackError, _die_with_parent

        heard = {role: threading.Event() for role in ("odom", "color_info")}
        topics = {"odom": BASE.odom_topic, "color_info": CAMERA.camera_info_topic}
        subscribers = [router.session.declare_subscriber(ros_key(self.namespace, topics[role]),
                                                         lambda _sample, seen=seen: seen.set())
                       for role, seen in heard.items()]
        try:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            command = [sys.executable, "-m", "services.app.cli", "sim", "ros2", *self.arguments,
                       "--connect", router.endpoint, "--namespace", self.namespace]
            with open(self.log_path, "wb") as log_file:
                self.process = subprocess.Popen(command, stdout=log_file, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
            deadline = time.monotonic() + self.ready_timeout_s
            while not all(seen.is_set() for seen in heard.values()):
                if self.process.poll() is not None:
                    raise StackError(f"the simulated ROS 2 robot exited with code {self.process.returncode} while "
                                     f"starting:\n{self.log_tail()}")
                if time.monotonic() > deadline:
                    silent = [topics[role] for role, seen in heard.items() if not seen.is_set()]
                    raise StackError(f"the simulated ROS 2 robot published nothing on {', '.join(silent)} within "
                                     f"{self.ready_timeout_s:.0f} s:\n{self.log_tail()}")
                time.sleep(0.1)
        except BaseException:
            self.close()
            raise
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()

    def check(self) -> None:
        """Raise ``StackError`` when the robot has exited (a scan without its robot cannot go on)."""
        from services.app.launcher import StackError

        if self.process is not None and self.process.poll() is not None:
            raise StackError(f"the simulated ROS 2 robot exited with code {self.process.returncode} during the "
                             f"scan:\n{self.log_tail()}")

    def watching(self, on_progress=None):
        """A scan-progress callback that first checks the robot (:meth:`check`), then calls ``on_progress``."""
        def watch(progress) -> None:
            self.check()
            if on_progress is not None:
                on_progress(progress)
        return watch

    def log_tail(self, lines: int = 30) -> str:
        """The last lines the robot wrote."""
        text = self.log_path.read_text(errors="replace") if self.log_path.exists() else ""
        return "--- sim ros2 log ---\n" + "\n".join(text.splitlines()[-lines:])

    def close(self, grace_s: float = 10.0) -> None:
        """Stop the robot: SIGTERM, then SIGKILL after ``grace_s``."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
