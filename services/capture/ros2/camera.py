"""A RealSense on a ROS 2 robot through zenoh-bridge-ros2dds: images, intrinsics and tf (docs/ros2.md).

:class:`Ros2Camera` is the capture rig's ``Camera`` (services.capture.rig) over the topics of
realsense2_camera (its defaults: ``/camera/camera/...``, ``align_depth.enable:=true``): it pairs
the colour image with the depth aligned to it by header stamp, takes K from the colour
CameraInfo, and the camera's pose at the pair's stamp from ``tf`` and ``tf_static``
(:class:`TfTree`: the chain from the odometry frame to the colour optical frame, dynamic edges
interpolated), so its frames carry ``T_world_cam`` with the odometry frame as the world.

Samples are taken from Zenoh by one thread per topic (keep-latest rings: a slow consumer loses
old images, never blocks the bridge) and decoded there; ``frame`` waits for a complete frame, and
says what is missing when none comes in time.
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh
import zenoh.ext

from common.geometry import make_pose, matrix_to_quat, quat_to_matrix
from common.logs import event
from services.capture.recordings import RecordedFrame
from services.capture.ros2.messages import (
    ColorImage,
    DepthImage,
    Intrinsics,
    RosMessageError,
    StampedTransform,
    decode_camera_info,
    decode_color,
    decode_depth,
    decode_tf,
    ros_key,
)

log = logging.getLogger(__name__)

DepthListener = Callable[[np.ndarray, float, np.ndarray], None]
"""Called with each aligned depth image: (depth (H, W) uint16, metres per unit, K (3, 3))."""


@dataclass
class Ros2CameraConfig:
    """A camera driven by realsense2_camera behind a zenoh-bridge-ros2dds."""

    namespace: str = ""
    """The bridge's ``namespace`` option (prefix of every key; "" or "/" for none)."""
    color_topic: str = "camera/camera/color/image_raw"
    """Colour sensor_msgs/Image (rgb8 or bgr8)."""
    depth_topic: str = "camera/camera/aligned_depth_to_color/image_raw"
    """Depth aligned to colour, sensor_msgs/Image (16UC1 mm or 32FC1 m), on the colour grid."""
    camera_info_topic: str = "camera/camera/color/camera_info"
    """The colour stream's sensor_msgs/CameraInfo (the aligned depth shares its grid)."""
    tf_topic: str = "tf"
    """Dynamic transforms, tf2_msgs/TFMessage (odom -> base_link from the base)."""
    tf_static_topic: str = "tf_static"
    """Static transforms (the camera's mount and its internal frames), TRANSIENT_LOCAL."""
    world_frame: str = "odom"
    """The frame frames' poses are given in (the base's odometry frame)."""
    optical_frame: str = "camera_color_optical_frame"
    """The colour optical frame (x right, y down, z forward) the images are in."""
    timeout_s: float = 2.0
    """``frame`` gives up after this long without a complete frame, seconds."""
    max_sync_gap_s: float = 0.02
    """Colour and depth are a pair when their stamps differ by at most this, seconds."""
    tf_tolerance_s: float = 0.1
    """A frame newer than the latest transform of a moving edge by at most this uses that
    transform (no extrapolation), seconds."""
    queue: int = 4
    """Images kept per stream while waiting for their partner."""

    def __post_init__(self) -> None:
        if not (self.timeout_s > 0 and self.max_sync_gap_s >= 0 and self.tf_tolerance_s >= 0 and self.queue >= 1):
            raise ValueError("ros2 camera: timeout_s > 0, max_sync_gap_s >= 0, tf_tolerance_s >= 0, queue >= 1 "
                             "expected")


# ---------------------------------------------------------------- tf


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, fraction: float) -> np.ndarray:
    """The rigid transform ``fraction`` (0..1) of the way from ``T0`` to ``T1`` (4, 4): translation
    linear, rotation by spherical linear interpolation."""
    q0, q1 = matrix_to_quat(T0[:3, :3]), matrix_to_quat(T1[:3, :3])
    if np.dot(q0, q1) < 0:
        q1 = -q1
    cos_angle = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    angle = math.acos(cos_angle)
    if angle < 1e-9:
        quat = q0
    else:
        quat = (math.sin((1 - fraction) * angle) * q0 + math.sin(fraction * angle) * q1) / math.sin(angle)
    return make_pose(quat_to_matrix(quat), (1 - fraction) * T0[:3, 3] + fraction * T1[:3, 3])


class _Edge:
    """One child frame's transforms in its parent, static or a time series."""

    def __init__(self, parent: str, static: bool):
        self.parent, self.static = parent, static
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []

    def add(self, stamp_s: float, T: np.ndarray, history_s: float) -> None:
        if self.static:
            self.stamps, self.poses = [stamp_s], [T]
            return
        index = bisect.bisect(self.stamps, stamp_s)
        self.stamps.insert(index, stamp_s)
        self.poses.insert(index, T)
        while self.stamps[-1] - self.stamps[0] > history_s:
            del self.stamps[0], self.poses[0]

    def at(self, stamp_s: float | None, tolerance_s: float, child: str) -> np.ndarray:
        if self.static or stamp_s is None:
            return self.poses[-1]
        if stamp_s > self.stamps[-1]:
            if stamp_s - self.stamps[-1] <= tolerance_s:
                return self.poses[-1]
            raise LookupError(f"tf {self.parent} -> {child}: latest transform at {self.stamps[-1]:.3f} s, "
                              f"{stamp_s - self.stamps[-1]:.3f} s before the frame at {stamp_s:.3f} s")
        if stamp_s < self.stamps[0]:
            raise LookupError(f"tf {self.parent} -> {child}: frame at {stamp_s:.3f} s is older than the kept "
                              f"transforms (from {self.stamps[0]:.3f} s)")
        index = bisect.bisect_left(self.stamps, stamp_s)
        if self.stamps[index] == stamp_s:
            return self.poses[index]
        t0, t1 = self.stamps[index - 1], self.stamps[index]
        return interpolate_pose(self.poses[index - 1], self.poses[index], (stamp_s - t0) / (t1 - t0))


class TfTree:
    """The transforms heard on tf and tf_static, and the chain between any two connected frames.

    Each frame has one parent (tf's rule: a transform naming a new parent replaces the old edge).
    Dynamic edges keep ``history_s`` of samples and are interpolated at a lookup's stamp.
    """

    def __init__(self, history_s: float = 10.0):
        self.history_s = history_s
        self._edges: dict[str, _Edge] = {}

    def add(self, transform: StampedTransform, static: bool) -> None:
        edge = self._edges.get(transform.child)
        if edge is None or edge.parent != transform.parent or edge.static != static:
            edge = self._edges[transform.child] = _Edge(transform.parent, static)
        edge.add(transform.stamp_s, transform.T_parent_child, self.history_s)

    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to its root."""
        chain = [frame]
        while chain[-1] in self._edges and len(chain) <= len(self._edges):
            chain.append(self._edges[chain[-1]].parent)
        return chain

    def _to_ancestor(self, chain: list[str], stamp_s: float | None, tolerance_s: float) -> np.ndarray:
        """T_ancestor_frame along ``chain`` (frame first, ancestor last)."""
        T = np.eye(4)
        for child in chain[:-1]:
            T = self._edges[child].at(stamp_s, tolerance_s, child) @ T
        return T

    def lookup(self, target: str, source: str, stamp_s: float | None = None, tolerance_s: float = 0.0) -> np.ndarray:
        """``T_target_source`` (4, 4) at ``stamp_s`` (None: each edge's latest); LookupError naming
        what is missing when the frames are not connected or a moving edge does not cover the stamp."""
        source_chain, target_chain = self._chain(source), self._chain(target)
        common = next((frame for frame in source_chain if frame in target_chain), None)
        if common is None:
            raise LookupError(f"no tf path from {target!r} to {source!r}: {source!r} reaches "
                              f"{' -> '.join(source_chain)}, {target!r} reaches {' -> '.join(target_chain)}")
        T_common_source = self._to_ancestor(source_chain[:source_chain.index(common) + 1], stamp_s, tolerance_s)
        T_common_target = self._to_ancestor(target_chain[:target_chain.index(common) + 1], stamp_s, tolerance_s)
        return np.linalg.inv(T_common_target) @ T_common_source


# ---------------------------------------------------------------- the camera


class _Stream:
    """One subscribed topic: its pump thread's counts and last rejection, for clear errors."""

    def __init__(self, key: str):
        self.key = key
        self.received = 0
        self.rejected = 0
        self.last_error = ""

    def describe(self) -> str:
        rejected = f", {self.rejected} rejected (last: {self.last_error})" if self.rejected else ""
        return f"{self.key!r}: {self.received} received{rejected}"


class Ros2Camera:
    """The capture rig's ``Camera`` over a Zenoh session to a zenoh-bridge-ros2dds (see the module doc).

    The session is the caller's; :meth:`close` undeclares the subscriptions and leaves it open.
    ``frame`` raises ``TimeoutError`` saying which topic or transform was missing.
    """

    has_poses = True

    def __init__(self, config: Ros2CameraConfig, session: zenoh.Session):
        self.config = config
        self._condition = threading.Condition()
        self._colors: deque[ColorImage] = deque(maxlen=config.queue)
        self._depths: deque[DepthImage] = deque(maxlen=config.queue)
        self._intrinsics: Intrinsics | None = None
        self._tf = TfTree()
        self._last_stamp_s = -math.inf
        self._depth_listeners: list[DepthListener] = []
        self._streams: dict[str, _Stream] = {}
        self._subscribers: list = []
        self._threads: list[threading.Thread] = []
        try:
            ring = zenoh.handlers.RingChannel
            self._subscribe(session.declare_subscriber, config.color_topic, ring(config.queue), self._on_color)
            self._subscribe(session.declare_subscriber, config.depth_topic, ring(config.queue), self._on_depth)
            self._subscribe(session.declare_subscriber, config.camera_info_topic, ring(2), self._on_camera_info)
            self._subscribe(session.declare_subscriber, config.tf_topic, ring(256), self._on_tf)
            history = zenoh.ext.HistoryConfig(detect_late_publishers=True)
            self._subscribe(lambda key, handler: zenoh.ext.declare_advanced_subscriber(session, key, handler,
                                                                                       history=history),
                            config.tf_static_topic, ring(64), self._on_tf_static)
        except BaseException:
            self.close()
            raise

    def _subscribe(self, declare, topic: str, handler, decode_into: Callable[[bytes], None]) -> None:
        key = ros_key(self.config.namespace, topic)
        subscriber = declare(key, handler)
        self._subscribers.append(subscriber)
        stream = self._streams[topic] = _Stream(key)
        thread = threading.Thread(target=self._pump, args=(subscriber.handler, stream, decode_into),
                                  name=f"ros2-camera-{topic}", daemon=True)
        thread.start()
        self._threads.append(thread)

    def _pump(self, channel, stream: _Stream, decode_into: Callable[[bytes], None]) -> None:
        while True:
            try:
                sample = channel.recv()
            except zenoh.ZError:  # undeclared: the camera is closing
                return
            try:
                decode_into(sample.payload.to_bytes())
                stream.received += 1
            except RosMessageError as exc:
                stream.rejected += 1
                stream.last_error = str(exc)
                if stream.rejected in (1, 10, 100) or stream.rejected % 1000 == 0:
                    event(log, logging.WARNING, "ros2 message rejected", key=stream.key, count=stream.rejected,
                          error=str(exc))

    def _check_frame_id(self, what: str, frame_id: str) -> None:
        if frame_id.lstrip("/") != self.config.optical_frame:
            raise RosMessageError(f"{what} is in frame {frame_id!r}, expected {self.config.optical_frame!r} "
                                  "(ros2 camera optical_frame)")

    def _on_color(self, payload: bytes) -> None:
        image = decode_color(payload)
        self._check_frame_id("colour image", image.frame_id)
        with self._condition:
            self._colors.append(image)
            self._condition.notify_all()

    def _on_depth(self, payload: bytes) -> None:
        image = decode_depth(payload)
        self._check_frame_id("aligned depth image", image.frame_id)
        with self._condition:
            self._depths.append(image)
            intrinsics, listeners = self._intrinsics, list(self._depth_listeners)
            self._condition.notify_all()
        if intrinsics is None or image.depth.shape != (intrinsics.height, intrinsics.width):
            return
        for listener in listeners:
            try:
                listener(image.depth, image.depth_scale, intrinsics.K)
            except Exception:  # a listener's failure must not stop the depth stream
                log.exception("depth listener failed")

    def _on_camera_info(self, payload: bytes) -> None:
        intrinsics = decode_camera_info(payload)
        self._check_frame_id("camera info", intrinsics.frame_id)
        with self._condition:
            self._intrinsics = intrinsics
            self._condition.notify_all()

    def _on_tf(self, payload: bytes, static: bool = False) -> None:
        transforms = decode_tf(payload)
        with self._condition:
            for transform in transforms:
                self._tf.add(transform, static)
            self._condition.notify_all()

    def _on_tf_static(self, payload: bytes) -> None:
        self._on_tf(payload, static=True)

    def add_depth_listener(self, listener: DepthListener) -> None:
        """Call ``listener(depth, depth_scale, K)`` with every aligned depth image (once K is known),
        from the depth stream's thread: e.g. the ROS 2 base's obstacle stop (``Ros2Base.observe_depth``)."""
        with self._condition:
            self._depth_listeners.append(listener)

    def lookup(self, target_frame: str) -> np.ndarray:
        """``T_target_optical`` (4, 4) by the latest transforms, e.g. ``lookup("base_link")``, the
        camera's mount on the base; LookupError when tf does not connect them."""
        with self._condition:
            return self._tf.lookup(target_frame, self.config.optical_frame)

    @property
    def exhausted(self) -> bool:
        """A live camera never runs out."""
        return False

    def skip(self, views: int) -> None:
        """A live camera has nothing to skip after a restart."""

    def _pair(self) -> tuple[ColorImage, DepthImage] | None:
        """The newest colour and depth images within ``max_sync_gap_s`` of each other, newer than
        the last frame given."""
        best = None
        for color in self._colors:
            if color.stamp_s <= self._last_stamp_s:
                continue
            for depth in self._depths:
                if abs(color.stamp_s - depth.stamp_s) <= self.config.max_sync_gap_s and (
                        best is None or color.stamp_s > best[0].stamp_s):
                    best = (color, depth)
        return best

    def frame(self) -> RecordedFrame:
        """The next colour + aligned depth pair with K and ``T_world_cam`` at its stamp; TimeoutError
        after ``timeout_s`` without one."""
        config = self.config
        deadline = time.monotonic() + config.timeout_s
        problem = ""
        with self._condition:
            while True:
                pair, intrinsics = self._pair(), self._intrinsics
                if pair is not None and intrinsics is not None:
                    color, depth = pair
                    if color.rgb.shape[:2] != depth.depth.shape or depth.depth.shape != (intrinsics.height,
                                                                                         intrinsics.width):
                        problem = (f"sizes disagree: colour {color.rgb.shape[1]}x{color.rgb.shape[0]}, depth "
                                   f"{depth.depth.shape[1]}x{depth.depth.shape[0]}, camera info "
                                   f"{intrinsics.width}x{intrinsics.height} (is the depth aligned to colour?)")
                    else:
                        try:
                            T_world_cam = self._tf.lookup(config.world_frame, config.optical_frame, color.stamp_s,
                                                          config.tf_tolerance_s)
                        except LookupError as exc:
                            problem = str(exc)
                        else:
                            self._last_stamp_s = color.stamp_s
                            return RecordedFrame(color=color.rgb, depth=depth.depth, depth_scale=depth.depth_scale,
                                                 K=intrinsics.K.copy(), timestamp_s=color.stamp_s,
                                                 T_world_cam=T_world_cam)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(self._starved(problem))
                self._condition.wait(min(remaining, 0.1))

    def _starved(self, problem: str) -> str:
        """What kept ``frame`` from a frame, for its TimeoutError."""
        config = self.config
        if not problem:
            if not self._colors or not self._depths or self._intrinsics is None:
                missing = [topic for topic, present in ((config.color_topic, self._colors),
                                                        (config.depth_topic, self._depths),
                                                        (config.camera_info_topic, self._intrinsics is not None))
                           if not present]
                problem = f"nothing usable on {', '.join(missing)}"
            elif self._pair() is None:
                problem = (f"no new colour and depth within {config.max_sync_gap_s} s of each other (latest colour "
                           f"{self._colors[-1].stamp_s:.3f} s, depth {self._depths[-1].stamp_s:.3f} s)")
        streams = "; ".join(stream.describe() for stream in self._streams.values())
        return f"ros2 camera: no frame in {config.timeout_s} s: {problem}. Streams: {streams}"

    def close(self) -> None:
        """Undeclare the subscriptions (their threads end with them)."""
        for subscriber in self._subscribers:
            try:
                subscriber.undeclare()
            except zenoh.ZError:  # the session closed first
                pass
        self._subscribers.clear()
        for thread in self._threads:
            thread.join(timeout=1.0)
