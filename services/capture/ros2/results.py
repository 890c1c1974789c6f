"""The scan's results back into ROS 2: the recomposition as markers, the map -> odom correction on tf.

:class:`RosResults` listens on the robot's ``recomposition`` and ``localisation/correction`` topics
(common.keys) and publishes, through zenoh-bridge-ros2dds, what RViz on the robot needs to show the
scan (docs/ros2.md, "Seeing the scan in RViz"): every new recomposition (paper §4: the placed
objects' boxes and the room layout) as a ``visualization_msgs/MarkerArray``, and fusion's
localisation correction ``T_map_odom`` as the ``map -> odom`` transform of a ``tf2_msgs/TFMessage``,
republished with a fresh stamp every ``tf_period_s`` because tf consumers drop transforms that stop
coming. The encoders are :mod:`.markers`'.

It runs on its own: Zenoh's callbacks only queue the payloads, and one daemon thread decodes,
encodes and publishes, so it keeps publishing while the capture service's loop blocks in a move.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh

from common import keys
from common.codec import Message, MessageError, decode
from common.geometry import is_rigid
from common.logs import event
from common.messages import LocalisationCorrection, Recomposition
from services.capture.ros2.markers import correction_tf, recomposition_markers
from services.capture.ros2.messages import ros_key

log = logging.getLogger(__name__)

QUEUE = 8
"""Payloads of one topic held for the publishing thread; a burst beyond it drops the oldest (only
the newest recomposition and correction are shown anyway)."""


@dataclass
class RosResultsConfig:
    """What the scan publishes to ROS 2 behind a zenoh-bridge-ros2dds, and under which names."""

    enabled: bool = True
    """Publish the results to ROS 2 (with a ros2 camera or base; the capture service reads it)."""
    namespace: str = ""
    """The bridge's ``namespace`` option (prefix of every key; "" or "/" for none), as the ros2
    camera's and base's."""
    markers_topic: str = "recompose/markers"
    """Topic of the recomposition's visualization_msgs/MarkerArray."""
    markers_period_s: float = 2.0
    """The latest markers are sent again this often, seconds, so an RViz started later shows them
    (the bridge's topics are volatile); 0: only when a recomposition comes."""
    tf_topic: str = "tf"
    """Topic of the map -> odom tf2_msgs/TFMessage (the robot's dynamic tf)."""
    publish_tf: bool = True
    """Publish map -> odom; turn it off when a ROS localiser (AMCL, slam_toolbox) publishes it: tf
    allows one parent per frame."""
    tf_period_s: float = 0.1
    """map -> odom is published this often, seconds, each time with a fresh stamp."""
    map_frame: str = "map"
    """Frame of the markers and parent of the correction: fusion's map frame."""
    odom_frame: str = "odom"
    """Child of the correction: the robot's odometry frame (the ros2 camera's ``world_frame``)."""

    def __post_init__(self) -> None:
        if not self.tf_period_s > 0 or not self.markers_period_s >= 0:
            raise ValueError(f"ros results: expected tf_period_s > 0 and markers_period_s >= 0, got "
                             f"{self.tf_period_s} and {self.markers_period_s}")
        if not self.map_frame or not self.odom_frame or self.map_frame == self.odom_frame:
            raise ValueError(f"ros results: expected two distinct frame ids, got {self.map_frame!r} and "
                             f"{self.odom_frame!r}")
        ros_key(self.namespace, self.markers_topic)  # a bad name fails here, not on the first publish
        ros_key(self.namespace, self.tf_topic)


class RosResults:
    """Publishes scan ``scan``'s recompositions and corrections of robot ``robot`` to ROS 2.

    The session is the caller's; :meth:`close` undeclares what this object declared, stops its
    thread and leaves the session open. Messages of another scan are ignored (counted in
    ``ignored``); a payload that does not decode is logged, counted in ``rejected`` and skipped.

    Every MarkerArray begins with a DELETEALL (:func:`~.markers.recomposition_markers`), so objects
    that left the recomposition disappear from RViz. ``map -> odom`` is published from the start,
    as ``T_map_odom`` (identity when not given) until the first correction: fusion's map starts as
    the odometry frame (its localiser holds identity until a registration moves it) and capture
    plans with identity until a correction comes, so identity is the scan's current belief, not a
    placeholder; publishing it at once lets RViz place the markers (in ``map``) around the robot (in
    ``odom``) before fusion's first correction. A capture service restarted mid-scan passes the
    correction it restored.

    Thread-safe: Zenoh's callbacks only append to bounded queues under a lock; one daemon thread
    does all decoding, encoding and publishing, so the two publishers see one writer.
    """

    def __init__(self, session: zenoh.Session, robot: str, scan: str, config: RosResultsConfig, *,
                 T_map_odom: np.ndarray | None = None, clock: Callable[[], float] = time.time):
        """``T_map_odom``: (4, 4) rigid, the correction to publish until one arrives (None:
        identity). ``clock``: the ROS stamps, seconds since the epoch (the robot's nodes must run on
        the same clock: wall time, synchronised, not ``use_sim_time``)."""
        self.config, self.scan = config, scan
        T = np.eye(4) if T_map_odom is None else np.array(T_map_odom, dtype=np.float64)
        if not is_rigid(T):
            raise ValueError(f"T_map_odom: expected a (4, 4) rigid transform, got\n{T}")
        self._T_map_odom = T
        self._clock = clock
        self.markers_key = ros_key(config.namespace, config.markers_topic)
        self.tf_key = ros_key(config.namespace, config.tf_topic)
        self._wake = threading.Condition()
        self._queues: dict[type[Message], deque[bytes]] = {Recomposition: deque(maxlen=QUEUE),
                                                           LocalisationCorrection: deque(maxlen=QUEUE)}
        self._closing = False
        self._failing: set[str] = set()
        """Keys whose last put failed (a failure is logged once, not every period)."""
        self.received = self.rejected = self.ignored = 0
        """Payloads heard; of them, those that did not decode, and those of another scan."""
        self.markers_published = self.tf_published = 0
        """MarkerArrays and TFMessages sent."""
        self._declared: list = []
        try:
            self._markers = self._declare(session.declare_publisher(self.markers_key,
                                                                    congestion_control=zenoh.CongestionControl.DROP))
            self._tf = self._declare(session.declare_publisher(self.tf_key,
                                                               congestion_control=zenoh.CongestionControl.DROP))
            for name, kind in ((keys.RECOMPOSITION, Recomposition), (keys.LOCALISATION, LocalisationCorrection)):
                self._declare(session.declare_subscriber(keys.topic(robot, name), self._queuer(kind)))
        except BaseException:
            self._undeclare()
            raise
        self._thread = threading.Thread(target=self._run, name="ros-results", daemon=True)
        self._thread.start()

    def _declare(self, entity):
        self._declared.append(entity)
        return entity

    def _queuer(self, kind: type[Message]) -> Callable[[zenoh.Sample], None]:
        """The Zenoh callback of ``kind``'s topic: copy the payload into its queue, wake the thread."""
        def queue(sample: zenoh.Sample) -> None:
            with self._wake:
                self._queues[kind].append(sample.payload.to_bytes())
                self.received += 1
                self._wake.notify()
        return queue

    @property
    def T_map_odom(self) -> np.ndarray:
        """(4, 4) the correction published now (a copy)."""
        with self._wake:
            return self._T_map_odom.copy()

    def counters(self) -> dict[str, int]:
        """received, rejected, ignored, markers_published, tf_published: for the service's Health."""
        with self._wake:
            return {"received": self.received, "rejected": self.rejected, "ignored": self.ignored,
                    "markers_published": self.markers_published, "tf_published": self.tf_published}

    # ------------------------------------------------------------ the publishing thread

    def _latest(self, kind: type[Message], payloads: list[bytes]) -> Message | None:
        """The last of ``payloads`` that decodes as ``kind`` and is of this scan, or None; the
        others are counted and the undecodable ones logged."""
        latest = None
        for payload in payloads:
            try:
                message = decode(payload, kind)
            except MessageError as exc:
                with self._wake:
                    self.rejected += 1
                    count = self.rejected
                event(log, logging.WARNING, "ros results: payload rejected", type=kind.__name__, count=count,
                      error=str(exc))
                continue
            if message.header.scan != self.scan:
                with self._wake:
                    self.ignored += 1
                continue
            latest = message
        return latest

    def _run(self) -> None:
        config = self.config
        next_tf_s = time.monotonic() if config.publish_tf else float("inf")
        next_markers_s = float("inf")
        shown: Recomposition | None = None
        while True:
            due_s = min(next_tf_s, next_markers_s)
            with self._wake:
                self._wake.wait_for(lambda: self._closing or any(self._queues.values()),
                                    None if due_s == float("inf") else max(0.0, due_s - time.monotonic()))
                if self._closing:
                    return
                pending = {kind: list(queue) for kind, queue in self._queues.items()}
                for queue in self._queues.values():
                    queue.clear()
            recomposition = self._latest(Recomposition, pending[Recomposition])
            correction = self._latest(LocalisationCorrection, pending[LocalisationCorrection])
            if correction is not None:
                with self._wake:
                    self._T_map_odom = correction.T_map_odom.copy()
            if recomposition is not None:
                shown = recomposition
            now_s = time.monotonic()
            if config.publish_tf and (correction is not None or now_s >= next_tf_s):
                if self._publish(self._tf, self.tf_key, correction_tf, self.T_map_odom, self._clock(),
                                 config.map_frame, config.odom_frame):
                    with self._wake:
                        self.tf_published += 1
                next_tf_s = now_s + config.tf_period_s
            if shown is not None and (recomposition is not None or now_s >= next_markers_s):
                if self._publish(self._markers, self.markers_key, recomposition_markers, shown, config.map_frame,
                                 stamp_s=self._clock()):
                    with self._wake:
                        self.markers_published += 1
                next_markers_s = now_s + config.markers_period_s if config.markers_period_s > 0 else float("inf")

    def _publish(self, publisher, key: str, encode: Callable[..., bytes], *args, **kwargs) -> bool:
        """Put ``encode(*args, **kwargs)`` on ``key``; whether it went. A failure is logged when
        publishing on the key starts failing and when it recovers, not every period, and never
        ends the thread."""
        try:
            publisher.put(encode(*args, **kwargs))
        except Exception as exc:  # zenoh.ZError once the session closes; an encoder's ValueError
            if key not in self._failing:
                event(log, logging.WARNING, "ros results: publishing failed", key=key,
                      error=f"{type(exc).__name__}: {exc}")
            self._failing.add(key)
            return False
        if key in self._failing:
            event(log, logging.INFO, "ros results: publishing again", key=key)
            self._failing.discard(key)
        return True

    # ------------------------------------------------------------ lifecycle

    def _undeclare(self) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError:  # the session closed first
                pass
        self._declared.clear()

    def close(self) -> None:
        """Stop the thread (after its current publication), then undeclare the subscribers and
        publishers. Idempotent."""
        with self._wake:
            self._closing = True
            self._wake.notify_all()
        self._thread.join(timeout=2.0)
        self._undeclare()

    def __enter__(self) -> RosResults:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
