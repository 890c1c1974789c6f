"""A camera and a base picked independently, composed into one capture backend.

The simulator is camera and base at once (backends.SimBackend). Anything else is a
:class:`Rig`: a camera (a RealSense, a recording) on a base, with the camera's mount on the
base (:class:`CameraMount`, a calibration file) turning the base's pose into the camera's. A
camera whose frames carry their own pose (a recording with poses) needs no mount; ``none`` is no
base at all (:class:`HandHeld`): the camera is carried, and the "base" pose is the camera's own,
projected on the floor.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np
import yaml

from common.geometry import camera_heading, camera_pose, is_rigid, make_pose, yaw_matrix
from common.messages import Odometry, RobotPose
from services.capture.backends import CapturedFrame, Move
from services.capture.recordings import RecordedFrame


class Camera(Protocol):
    """An RGB-D camera without a body."""

    has_poses: bool
    """Its frames carry ``T_world_cam`` (a recording with poses); else the base and mount give it."""

    @property
    def exhausted(self) -> bool:
        """No frame is left (a recording's end); a live camera never is."""

    def frame(self) -> RecordedFrame:
        """The next frame, colour and depth on one grid."""

    def skip(self, views: int) -> None:
        """Resume after a restart ``views`` views in: a recording drops that many, a live camera nothing."""

    def close(self) -> None:
        """Release the device or file."""


class Base(Protocol):
    """A mobile base: where it is, and moving it."""

    @property
    def pose(self) -> RobotPose: ...

    @property
    def odometry(self) -> Odometry: ...

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move: ...

    def restore(self, pose: RobotPose, camera_pitch: float) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class CameraMount:
    """Where the camera sits on the base: ``T_base_cam``, the camera's optical frame (x right,
    y down, z forward) in the base frame (x forward, y left, z up, on the floor).

    A calibration file (YAML) gives either the whole transform, ``T_base_cam: [[...] x4]``, or
    ``translation_m: [x, y, z]`` with ``yaw_deg`` (heading of the optical axis from the base's
    +x, default 0) and ``tilt_deg`` (downward tilt, default 0).
    """

    def __init__(self, T_base_cam: np.ndarray):
        T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if not is_rigid(T_base_cam):
            raise ValueError(f"camera mount: T_base_cam is not a rigid transform:\n{T_base_cam}")
        self.T_base_cam = T_base_cam

    @classmethod
    def load(cls, path: Path | str) -> CameraMount:
        """Read a calibration file (ValueError naming the file for anything malformed)."""
        try:
            data = yaml.safe_load(Path(path).read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f"camera mount {path}: {exc}") from exc
        if not isinstance(data, dict):
            raise ValueError(f"camera mount {path}: expected a mapping with T_base_cam or translation_m")
        try:
            if "T_base_cam" in data:
                return cls(np.array(data["T_base_cam"], dtype=np.float64).reshape(4, 4))
            translation = np.array(data["translation_m"], dtype=np.float64).reshape(3)
            yaw, tilt = math.radians(float(data.get("yaw_deg", 0.0))), math.radians(float(data.get("tilt_deg", 0.0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"camera mount {path}: {type(exc).__name__}: {exc}") from exc
        return cls(camera_pose(translation, yaw, tilt))

    @property
    def tilt(self) -> float:
        """Downward tilt of the optical axis, radians."""
        return camera_heading(self.T_base_cam)[1]

    def camera_pose(self, pose: RobotPose) -> np.ndarray:
        """``T_world_cam`` with the base at ``pose``."""
        T_world_base = make_pose(yaw_matrix(pose.yaw), np.array([pose.x, pose.y, 0.0]))
        return T_world_base @ self.T_base_cam


class HandHeld:
    """No base (``capture.base: none``): the camera is carried, and its pose is the base's.

    It cannot drive, so a goal with a path fails at once; odometry is the camera's path on the
    floor and the time between its first and last frame.
    """

    def __init__(self) -> None:
        self._pose = RobotPose()
        self.pitch = 0.0
        self._distance_m = 0.0
        self._first_s: float | None = None
        self._last_s = 0.0

    def follow(self, T_world_cam: np.ndarray, timestamp_s: float) -> None:
        """The camera was at ``T_world_cam`` at ``timestamp_s``."""
        yaw, self.pitch = camera_heading(T_world_cam)
        x, y = float(T_world_cam[0, 3]), float(T_world_cam[1, 3])
        if self._first_s is None:
            self._first_s = timestamp_s
        else:
            self._distance_m += math.hypot(x - self._pose.x, y - self._pose.y)
        self._pose, self._last_s = RobotPose(x=x, y=y, yaw=yaw), timestamp_s

    @property
    def pose(self) -> RobotPose:
        return self._pose

    @property
    def odometry(self) -> Odometry:
        motion_s = 0.0 if self._first_s is None else max(0.0, self._last_s - self._first_s)
        return Odometry(distance_m=self._distance_m, motion_s=motion_s)

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move:
        if len(waypoints):
            return Move(reached=False, pose=self._pose, detail="no base to drive: the camera is hand-held (base none)")
        return Move(reached=True, pose=self._pose)

    def restore(self, pose: RobotPose, camera_pitch: float) -> None:
        self._pose, self.pitch = pose, camera_pitch

    def stop(self) -> None:
        """Nothing moves by itself."""

    def close(self) -> None:
        """Nothing to release."""


class Rig:
    """A camera on a base, as the capture service's backend (backends.CaptureBackend)."""

    def __init__(self, camera: Camera, base: Base, mount: CameraMount | None):
        if not camera.has_poses and isinstance(base, HandHeld):
            raise ValueError("this camera's frames carry no pose and base none has no odometry: a hand-held "
                             "scan needs a recording with poses or an odometry sidecar (recompose scan-file)")
        if not camera.has_poses and mount is None:
            raise ValueError("a camera on a base needs its mount calibration (capture.mount)")
        self.camera, self.base, self.mount = camera, base, mount
        self._last_pose: np.ndarray | None = None

    @property
    def pose(self) -> RobotPose:
        return self.base.pose

    @property
    def camera_pitch(self) -> float:
        if isinstance(self.base, HandHeld):
            return self.base.pitch
        return self.mount.tilt if self.mount is not None else 0.0

    @property
    def camera_pose(self) -> np.ndarray:
        if self._last_pose is not None:
            return self._last_pose  # where the last frame was taken: the view's pose
        if self.mount is None:
            raise RuntimeError("the camera's pose is known once it has captured a frame")
        return self.mount.camera_pose(self.base.pose)

    @property
    def odometry(self) -> Odometry:
        return self.base.odometry

    @property
    def exhausted(self) -> bool:
        return self.camera.exhausted

    def capture(self) -> CapturedFrame:
        frame = self.camera.frame()
        pose = frame.T_world_cam if frame.T_world_cam is not None else self.mount.camera_pose(self.base.pose)
        if isinstance(self.base, HandHeld):
            self.base.follow(pose, frame.timestamp_s)
        self._last_pose = pose
        return CapturedFrame(color=frame.color, depth=frame.depth, depth_scale=frame.depth_scale, K=frame.K,
                             T_odom_cam=pose)

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move:
        return self.base.move(waypoints, final_yaw, camera_pitch)

    def restore(self, pose: RobotPose, camera_pitch: float, views: int) -> None:
        self.base.restore(pose, camera_pitch)
        self.camera.skip(views)

    def stop(self) -> None:
        self.base.stop()

    def close(self) -> None:
        try:
            self.base.stop()
        finally:
            self.camera.close()
            self.base.close()
