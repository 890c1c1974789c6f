"""A ROS 2 base driven by Nav2's ``NavigateToPose`` action through zenoh-bridge-ros2dds (docs/ros2.md).

:class:`Nav2Base` is the capture rig's ``Base`` (services.capture.rig) for a robot that runs Nav2:
instead of following the waypoints itself (:class:`~services.capture.ros2.base.Ros2Base`), it
hands the goal to Nav2, which plans around its costmaps, drives, recovers, and reports.

How the bridge carries a ROS 2 action (github.com/eclipse-zenoh/zenoh-plugin-ros2dds at commit
09d68c0: src/route_action_srv.rs, src/route_service_srv.rs, src/ros2_utils.rs, and the test
zenoh-test-ros2dds/tests/test_zenoh_client_ros_action.rs). The action ``/ns/name`` becomes five
Zenoh entities under the key prefix ``ros_key(namespace, name)``:

- ``<prefix>/_action/send_goal``, ``<prefix>/_action/get_result``, ``<prefix>/_action/cancel_goal``:
  queryables. The query payload is the service's *request* as CDR with its 4-byte encapsulation
  header and **without** the 16-byte DDS request id (the bridge inserts one), the reply payload the
  *response* likewise (the bridge strips it): ``<Action>_SendGoal_Request {UUID goal_id; Goal goal}``
  → ``{bool accepted; Time stamp}``; ``<Action>_GetResult_Request {UUID goal_id}`` → ``{int8
  status; Result result}``, answered only once the goal is terminal; ``action_msgs/srv/CancelGoal``
  ``{GoalInfo goal_info}`` → ``{int8 return_code; GoalInfo[] goals_canceling}`` (a zero id and
  stamp cancel every goal);
- ``<prefix>/_action/feedback`` (``<Action>_FeedbackMessage {UUID goal_id; Feedback feedback}``) and
  ``<prefix>/_action/status`` (``action_msgs/msg/GoalStatusArray``): topics like any other.

The client picks the goal id (a random 16-byte UUID). The bridge's own timeouts apply only to ROS
clients of Zenoh servers; a Zenoh client's query lives as long as its own ``timeout``, so the
get_result query here is given the whole move's time.

Nav2's ``NavigateToPose`` layout differs between distributions (nav2_msgs/action/NavigateToPose
.action on each branch of github.com/ros-navigation/navigation2): Humble's result is an empty
message, Iron's an ``error_code``, Jazzy's and Kilted's ``error_code`` and ``error_msg``, and
Lyrical/Rolling's feedback has two tracking errors more. CDR carries no field names, so
:data:`NAV2_DISTROS` names each layout and the config says which one the robot runs; a wrong one
shows as a :class:`RosMessageError` on the first result or feedback.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from common.geometry import matrix_yaw, quat_to_matrix, wrap_angle, yaw_to_quat
from common.logs import event
from common.messages import RobotPose
from services.capture.backends import Move
from services.capture.ros2.base import inside_polygon
from services.capture.ros2.messages import (
    MAX_SMALL_BYTES,
    OdometrySample,
    RosMessageError,
    decode_odometry,
    ros_key,
)
from services.capture.ros2.odometry import OdometryTracking

log = logging.getLogger(__name__)

ACTION = "nav2_msgs/action/NavigateToPose"
CANCEL_GOAL = "action_msgs/srv/CancelGoal"
STATUS_NAMES = {0: "UNKNOWN", 1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED", 5: "CANCELED",
                6: "ABORTED"}
"""action_msgs/msg/GoalStatus's STATUS_* constants."""
SUCCEEDED, CANCELED, ABORTED = 4, 5, 6
CANCEL_RETURN_CODES = {0: "ERROR_NONE", 1: "ERROR_REJECTED", 2: "ERROR_UNKNOWN_GOAL_ID", 3: "ERROR_GOAL_TERMINATED"}
"""action_msgs/srv/CancelGoal's response return codes."""

_GOAL = "geometry_msgs/PoseStamped pose\nstring behavior_tree\n"
_FEEDBACK = ("geometry_msgs/PoseStamped current_pose\nbuiltin_interfaces/Duration navigation_time\n"
             "builtin_interfaces/Duration estimated_time_remaining\nint16 number_of_recoveries\n"
             "float32 distance_remaining\n")
NAV2_DISTROS: dict[str, tuple[str, str]] = {
    "humble": ("std_msgs/Empty result\n", _FEEDBACK),
    "iron": ("uint16 error_code\n", _FEEDBACK),
    "jazzy": ("uint16 error_code\nstring error_msg\n", _FEEDBACK),
    "kilted": ("uint16 error_code\nstring error_msg\n", _FEEDBACK),
    "lyrical": ("uint16 error_code\nstring error_msg\n",
                _FEEDBACK + "float32 position_tracking_error\nfloat32 heading_tracking_error\n"),
}
"""NavigateToPose's (result, feedback) definitions per Nav2 distribution; the goal is the same in all."""


@dataclass
class NavResult:
    """A NavigateToPose get_result reply."""

    status: int
    """action_msgs/GoalStatus status (4 SUCCEEDED, 5 CANCELED, 6 ABORTED, 0 UNKNOWN goal)."""
    error_code: int = 0
    """Nav2's error code (0 NONE; always 0 on Humble, whose result has none)."""
    error_msg: str = ""
    """Nav2's reason, Jazzy on ("" before)."""


@dataclass
class NavFeedback:
    """A NavigateToPose feedback message, the fields this base uses."""

    goal_id: bytes
    """The 16-byte goal UUID it is about."""
    current_pose: RobotPose
    """Where Nav2 has the robot, in its global frame (``map``), metres and radians."""
    distance_remaining: float
    """Nav2's remaining path length, metres."""
    number_of_recoveries: int
    """Recovery behaviours run so far for this goal."""


class Nav2Codec:
    """CDR of the NavigateToPose action's services and topics for one Nav2 distribution, both ways
    (the client's requests and a server's replies, so a test server speaks the same layout)."""

    def __init__(self, distro: str = "humble"):
        if distro not in NAV2_DISTROS:
            raise ValueError(f"nav2 distro: expected one of {sorted(NAV2_DISTROS)}, got {distro!r}")
        self.distro = distro
        result, feedback = NAV2_DISTROS[distro]
        definitions = {
            f"{ACTION}_Goal": _GOAL, f"{ACTION}_Result": result, f"{ACTION}_Feedback": feedback,
            f"{ACTION}_SendGoal_Request": f"unique_identifier_msgs/UUID goal_id\n{ACTION}_Goal goal\n",
            f"{ACTION}_SendGoal_Response": "bool accepted\nbuiltin_interfaces/Time stamp\n",
            f"{ACTION}_GetResult_Request": "unique_identifier_msgs/UUID goal_id\n",
            f"{ACTION}_GetResult_Response": f"int8 status\n{ACTION}_Result result\n",
            f"{ACTION}_FeedbackMessage": f"unique_identifier_msgs/UUID goal_id\n{ACTION}_Feedback feedback\n",
            f"{CANCEL_GOAL}_Request": "action_msgs/GoalInfo goal_info\n",
            f"{CANCEL_GOAL}_Response": "int8 return_code\naction_msgs/GoalInfo[] goals_canceling\n",
        }
        self.store = get_typestore(Stores.ROS2_HUMBLE)
        self._stored_names: dict[str, str] = {}
        """Our type name -> rosbags' (which files a ``pkg/srv/Name`` under ``pkg/srv/msg/Name``)."""
        for name, text in definitions.items():  # in dependency order: each refers only to earlier ones
            types = get_types_from_msg(text, name)
            self.store.register(types)
            self._stored_names[name] = next(iter(types))

    def _type(self, typename: str):
        return self.store.types[self._stored_names.get(typename, typename)]

    def _new(self, typename: str, **fields):
        return self._type(typename)(**fields)

    def _encode(self, typename: str, **fields) -> bytes:
        stored = self._stored_names.get(typename, typename)
        return bytes(self.store.serialize_cdr(self._new(typename, **fields), stored))

    def _decode(self, payload: bytes, typename: str):
        if len(payload) > MAX_SMALL_BYTES:
            raise RosMessageError(f"{typename}: payload of {len(payload)} bytes exceeds the {MAX_SMALL_BYTES}-byte limit")
        try:
            return self.store.deserialize_cdr(bytes(payload), self._stored_names.get(typename, typename))
        except Exception as exc:  # rosbags raises SerdeError, struct.error, ValueError... on bad bytes
            raise RosMessageError(f"{typename}: not valid CDR for Nav2 {self.distro} ({len(payload)} bytes; is the "
                                  f"robot's Nav2 distribution {self.distro!r}?): {exc}") from exc

    def _uuid(self, goal_id: bytes):
        if len(goal_id) != 16:
            raise ValueError(f"goal id: expected 16 bytes, got {len(goal_id)}")
        return self._new("unique_identifier_msgs/msg/UUID", uuid=np.frombuffer(goal_id, np.uint8).copy())

    def _time(self, stamp_s: float):
        sec = int(math.floor(stamp_s))
        return self._new("builtin_interfaces/msg/Time", sec=sec, nanosec=min(int((stamp_s - sec) * 1e9), 999_999_999))

    def _pose_stamped(self, pose: RobotPose, frame_id: str, stamp_s: float):
        w, x, y, z = yaw_to_quat(pose.yaw)
        return self._new("geometry_msgs/msg/PoseStamped",
                         header=self._new("std_msgs/msg/Header", stamp=self._time(stamp_s), frame_id=frame_id),
                         pose=self._new("geometry_msgs/msg/Pose",
                                        position=self._new("geometry_msgs/msg/Point", x=pose.x, y=pose.y, z=0.0),
                                        orientation=self._new("geometry_msgs/msg/Quaternion", x=float(x), y=float(y),
                                                              z=float(z), w=float(w))))

    @staticmethod
    def _planar(pose_stamped, typename: str) -> RobotPose:
        position, q = pose_stamped.pose.position, pose_stamped.pose.orientation
        values = (position.x, position.y, q.w, q.x, q.y, q.z)
        if not all(math.isfinite(value) for value in values) or abs(math.hypot(q.w, q.x, q.y, q.z) - 1) > 0.1:
            raise RosMessageError(f"{typename}: pose is not finite with a unit quaternion: {values}")
        yaw = float(matrix_yaw(quat_to_matrix(np.array([q.w, q.x, q.y, q.z]))))
        return RobotPose(x=float(position.x), y=float(position.y), yaw=yaw)

    # ------------------------------------------------------------ send_goal

    def encode_send_goal(self, goal_id: bytes, goal: RobotPose, frame_id: str, stamp_s: float = 0.0,
                         behavior_tree: str = "") -> bytes:
        """A SendGoal request: go to ``goal`` (x, y m, yaw rad) in ``frame_id``; stamp 0 asks for the
        latest transform, ``behavior_tree`` "" for bt_navigator's default tree."""
        if not all(math.isfinite(value) for value in (goal.x, goal.y, goal.yaw)):
            raise ValueError(f"nav2 goal: expected a finite pose, got {goal}")
        return self._encode(f"{ACTION}_SendGoal_Request", goal_id=self._uuid(goal_id),
                            goal=self._new(f"{ACTION}_Goal", pose=self._pose_stamped(goal, frame_id, stamp_s),
                                           behavior_tree=behavior_tree))

    def decode_send_goal(self, payload: bytes) -> tuple[bytes, RobotPose, str]:
        """(goal id, goal pose, its frame id) of a SendGoal request."""
        typename = f"{ACTION}_SendGoal_Request"
        message = self._decode(payload, typename)
        return (bytes(message.goal_id.uuid), self._planar(message.goal.pose, typename),
                message.goal.pose.header.frame_id)

    def encode_send_goal_response(self, accepted: bool, stamp_s: float) -> bytes:
        return self._encode(f"{ACTION}_SendGoal_Response", accepted=accepted, stamp=self._time(stamp_s))

    def decode_send_goal_response(self, payload: bytes) -> bool:
        """Whether the goal was accepted."""
        return bool(self._decode(payload, f"{ACTION}_SendGoal_Response").accepted)

    # ------------------------------------------------------------ get_result

    def encode_goal_id(self, goal_id: bytes) -> bytes:
        """A GetResult request for ``goal_id``."""
        return self._encode(f"{ACTION}_GetResult_Request", goal_id=self._uuid(goal_id))

    def decode_goal_id(self, payload: bytes) -> bytes:
        return bytes(self._decode(payload, f"{ACTION}_GetResult_Request").goal_id.uuid)

    def encode_result(self, result: NavResult) -> bytes:
        """A GetResult response; the fields this distribution's result lacks are dropped."""
        fields = self._type(f"{ACTION}_Result").__dataclass_fields__
        if "result" in fields:
            content = {"result": self._new("std_msgs/msg/Empty", structure_needs_at_least_one_member=0)}
        else:
            content = {"error_code": result.error_code, **({"error_msg": result.error_msg} if "error_msg" in fields
                                                          else {})}
        return self._encode(f"{ACTION}_GetResult_Response", status=result.status,
                            result=self._new(f"{ACTION}_Result", **content))

    def decode_result(self, payload: bytes) -> NavResult:
        message = self._decode(payload, f"{ACTION}_GetResult_Response")
        if message.status not in STATUS_NAMES:
            raise RosMessageError(f"{ACTION}_GetResult_Response: status {message.status} is not a GoalStatus")
        return NavResult(status=int(message.status), error_code=int(getattr(message.result, "error_code", 0)),
                         error_msg=str(getattr(message.result, "error_msg", "")))

    # ------------------------------------------------------------ feedback

    def encode_feedback(self, feedback: NavFeedback, frame_id: str, stamp_s: float) -> bytes:
        fields = self._type(f"{ACTION}_Feedback").__dataclass_fields__
        duration = self._new("builtin_interfaces/msg/Duration", sec=0, nanosec=0)
        extra = {name: 0.0 for name in ("position_tracking_error", "heading_tracking_error") if name in fields}
        content = self._new(f"{ACTION}_Feedback", current_pose=self._pose_stamped(feedback.current_pose, frame_id,
                                                                                  stamp_s),
                            navigation_time=duration, estimated_time_remaining=duration,
                            number_of_recoveries=feedback.number_of_recoveries,
                            distance_remaining=feedback.distance_remaining, **extra)
        return self._encode(f"{ACTION}_FeedbackMessage", goal_id=self._uuid(feedback.goal_id), feedback=content)

    def decode_feedback(self, payload: bytes) -> NavFeedback:
        typename = f"{ACTION}_FeedbackMessage"
        message = self._decode(payload, typename)
        content = message.feedback
        if not math.isfinite(content.distance_remaining):
            raise RosMessageError(f"{typename}: distance_remaining {content.distance_remaining} is not finite")
        return NavFeedback(goal_id=bytes(message.goal_id.uuid), current_pose=self._planar(content.current_pose,
                                                                                           typename),
                           distance_remaining=float(content.distance_remaining),
                           number_of_recoveries=int(content.number_of_recoveries))

    # ------------------------------------------------------------ cancel_goal

    def encode_cancel(self, goal_id: bytes | None) -> bytes:
        """A CancelGoal request for ``goal_id`` (None: every goal of the server)."""
        info = self._new("action_msgs/msg/GoalInfo", goal_id=self._uuid(goal_id or bytes(16)), stamp=self._time(0.0))
        return self._encode(f"{CANCEL_GOAL}_Request", goal_info=info)

    def decode_cancel(self, payload: bytes) -> bytes | None:
        """The goal id a CancelGoal request names (None: all)."""
        goal_id = bytes(self._decode(payload, f"{CANCEL_GOAL}_Request").goal_info.goal_id.uuid)
        return None if goal_id == bytes(16) else goal_id

    def encode_cancel_response(self, return_code: int, goal_ids: list[bytes]) -> bytes:
        infos = [self._new("action_msgs/msg/GoalInfo", goal_id=self._uuid(goal_id), stamp=self._time(0.0))
                 for goal_id in goal_ids]
        return self._encode(f"{CANCEL_GOAL}_Response", return_code=return_code, goals_canceling=infos)

    def decode_cancel_response(self, payload: bytes) -> tuple[int, list[bytes]]:
        """(return code, ids of the goals now canceling)."""
        message = self._decode(payload, f"{CANCEL_GOAL}_Response")
        return int(message.return_code), [bytes(info.goal_id.uuid) for info in message.goals_canceling]


def action_keys(namespace: str, action: str) -> dict[str, str]:
    """The Zenoh keys of ``action``'s send_goal, get_result, cancel_goal, feedback and status."""
    return {part: ros_key(namespace, f"{action}/_action/{part}")
            for part in ("send_goal", "get_result", "cancel_goal", "feedback", "status")}


# ---------------------------------------------------------------- the base


@dataclass
class Nav2BaseConfig:
    """A ROS 2 robot running Nav2, behind a zenoh-bridge-ros2dds."""

    namespace: str = ""
    """The bridge's ``namespace`` option (prefix of every key; "" or "/" for none)."""
    action: str = "navigate_to_pose"
    """bt_navigator's NavigateToPose action name."""
    distro: str = "humble"
    """The robot's Nav2 distribution, for the action's wire layout: a key of NAV2_DISTROS."""
    odom_topic: str = "odom"
    """Topic of the base's nav_msgs/Odometry (poses and distance travelled are the odometry's)."""
    goal_frame: str = "odom"
    """Frame the goals are sent in: the waypoints' frame; Nav2 transforms them to its global frame by tf."""
    behavior_tree: str = ""
    """Behaviour tree file for the goals; "" is bt_navigator's default."""
    request_timeout_s: float = 2.0
    """How long send_goal and cancel_goal may take to answer, seconds."""
    move_timeout_s: float = 120.0
    """A move is cancelled, not reached, after this long, seconds."""
    result_grace_s: float = 3.0
    """After a cancel, how long the goal's final result is awaited, seconds."""
    connect_timeout_s: float = 5.0
    """How long the constructor waits for the first odometry, seconds."""
    geofence: list[list[float]] = field(default_factory=list)
    """Polygon (x, y) in the odometry frame, metres, the goals must lie in: a goal outside it is
    refused before anything is sent. Nav2 plans the path between, so keep that inside with a keepout
    filter on its costmaps; empty: none."""

    def __post_init__(self) -> None:
        if self.geofence:
            inside_polygon(np.zeros((1, 2)), np.asarray(self.geofence, dtype=np.float64))  # its shape, now
        for name in ("request_timeout_s", "move_timeout_s", "result_grace_s", "connect_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"nav2 base {name}: expected > 0, got {getattr(self, name)}")
        if self.distro not in NAV2_DISTROS:
            raise ValueError(f"nav2 base distro: expected one of {sorted(NAV2_DISTROS)}, got {self.distro!r}")


class Nav2Base(OdometryTracking):
    """The capture rig's ``Base`` that moves by Nav2 NavigateToPose goals (see the module doc).

    ``move`` sends only the LAST waypoint, with ``final_yaw``: Nav2 plans its own path on its
    costmaps, which know obstacles our plan does not, so intermediate points would only constrain
    it; ``NavigateThroughPoses`` is the action that would pass them all. The session is the
    caller's; :meth:`close` cancels the active goal and undeclares what this base declared.
    """

    POLL_S = 0.02
    """How often a waiting move checks for a result, a stop, or its deadline, seconds."""

    def __init__(self, config: Nav2BaseConfig, session: zenoh.Session):
        self.config = config
        self.codec = Nav2Codec(config.distro)
        self.keys = action_keys(config.namespace, config.action)
        self.odom_key = ros_key(config.namespace, config.odom_topic)
        self._session = session
        self._lock = threading.Condition()
        self._latest: OdometrySample | None = None
        self._distance_m = self._motion_s = 0.0
        self._goal_id: bytes | None = None
        self._stop_requested = threading.Event()
        self._feedback: NavFeedback | None = None
        self.rejected = 0
        """Odometry and feedback payloads that did not decode."""
        self._subscribers = [session.declare_subscriber(self.odom_key, self._on_odometry),
                             session.declare_subscriber(self.keys["feedback"], self._on_feedback)]
        with self._lock:
            if not self._lock.wait_for(lambda: self._latest is not None, config.connect_timeout_s):
                self._undeclare()
                raise TimeoutError(f"nav2 base: no nav_msgs/Odometry on {self.odom_key!r} within "
                                   f"{config.connect_timeout_s} s ({self.rejected} undecodable); is the "
                                   f"zenoh-bridge-ros2dds up with namespace {config.namespace!r}?")

    def _rejected(self, what: str, exc: RosMessageError) -> None:
        with self._lock:
            self.rejected += 1
            if self.rejected in (1, 10, 100) or self.rejected % 1000 == 0:
                event(log, logging.WARNING, f"{what} rejected", count=self.rejected, error=str(exc))

    def _on_odometry(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: decode one Odometry (bounded) and keep it."""
        try:
            odometry = decode_odometry(sample.payload.to_bytes())
        except RosMessageError as exc:
            self._rejected("odometry", exc)
            return
        with self._lock:
            self._track(odometry)
            self._lock.notify_all()

    def _on_feedback(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: keep the feedback of the active goal (others' goals are ignored)."""
        try:
            feedback = self.codec.decode_feedback(sample.payload.to_bytes())
        except RosMessageError as exc:
            self._rejected("nav2 feedback", exc)
            return
        with self._lock:
            if feedback.goal_id == self._goal_id:
                self._feedback = feedback

    # ------------------------------------------------------------ Base protocol

    def move(self, waypoints: np.ndarray, final_yaw: float | None, camera_pitch: float | None) -> Move:
        """Have Nav2 take the base to the last of ``waypoints`` (N, 2, the ``goal_frame``, metres),
        facing ``final_yaw`` (radians; None: the heading of the last leg). ``camera_pitch`` is
        ignored (fixed mount). Reached only when Nav2 reports SUCCEEDED; a rejection, ABORTED,
        CANCELED, a timeout (the goal is then cancelled) or a silent server is not reached, said in
        ``detail``. A reply that is not valid CDR raises :class:`RosMessageError` after cancelling."""
        waypoints = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2) if np.size(waypoints) else np.zeros((0, 2))
        if not len(waypoints) or not np.isfinite(waypoints).all():
            raise ValueError(f"nav2 move: expected (N >= 1, 2) finite waypoints, got {waypoints.tolist()}")
        start = self.pose
        goal = RobotPose(x=float(waypoints[-1, 0]), y=float(waypoints[-1, 1]),
                         yaw=self._goal_yaw(start, waypoints, final_yaw))
        if self.config.geofence and not inside_polygon([[goal.x, goal.y]], self.config.geofence)[0]:
            return Move(reached=False, pose=start,
                        detail=f"refused before moving: the goal ({goal.x:.2f}, {goal.y:.2f}) is outside the geofence")
        goal_id = uuid.uuid4().bytes
        started = time.monotonic()
        with self._lock:
            self._goal_id, self._feedback = goal_id, None
        self._stop_requested.clear()
        try:
            return self._navigate(goal_id, goal, started + self.config.move_timeout_s)
        except BaseException:
            self._cancel(goal_id)
            raise
        finally:
            with self._lock:
                self._goal_id = None
                self._motion_s += time.monotonic() - started

    @staticmethod
    def _goal_yaw(start: RobotPose, waypoints: np.ndarray, final_yaw: float | None) -> float:
        if final_yaw is not None:
            if not math.isfinite(final_yaw):
                raise ValueError(f"nav2 move: final_yaw must be finite, got {final_yaw}")
            return float(wrap_angle(final_yaw))
        previous = waypoints[-2] if len(waypoints) > 1 else np.array([start.x, start.y])
        leg = waypoints[-1] - previous
        return math.atan2(leg[1], leg[0]) if np.hypot(*leg) > 1e-6 else start.yaw

    def _request(self, key: str, payload: bytes, timeout_s: float) -> bytes | str:
        """The payload of the first reply to a query on ``key``, or why there is none."""
        for reply in self._session.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            return f"error reply from {key!r}: {reply.err.payload.to_bytes()[:200]!r}"
        return f"no reply from {key!r} (no action server behind the bridge?)"

    def _navigate(self, goal_id: bytes, goal: RobotPose, deadline: float) -> Move:
        config = self.config
        request = self.codec.encode_send_goal(goal_id, goal, config.goal_frame, behavior_tree=config.behavior_tree)
        answer = self._request(self.keys["send_goal"], request, config.request_timeout_s)
        if isinstance(answer, str):
            cancel = self._cancel(goal_id)  # the goal may have been accepted and the reply lost
            return Move(reached=False, pose=self.pose, detail=f"send_goal failed within {config.request_timeout_s} s: "
                        f"{answer}; {cancel}")
        if not self.codec.decode_send_goal_response(answer):
            return Move(reached=False, pose=self.pose, detail=f"Nav2 rejected the goal ({goal.x:.2f}, {goal.y:.2f}, "
                        f"yaw {goal.yaw:.2f}) in {config.goal_frame!r}")
        event(log, logging.INFO, "nav2 goal accepted", goal=(goal.x, goal.y, goal.yaw), id=goal_id.hex())
        replies = self._session.get(self.keys["get_result"], payload=self.codec.encode_goal_id(goal_id),
                                    timeout=max(deadline - time.monotonic(), 0.0) + config.result_grace_s)
        why_cancelled = None
        cancel_deadline = math.inf
        while True:
            try:
                reply = replies.try_recv()
            except zenoh.ZError:  # the query ended without a reply
                reply = "no reply to get_result (the bridge or Nav2 went away?)"
            if reply is not None:
                if why_cancelled is None and self._stop_requested.is_set():
                    why_cancelled = "stopped"  # stop() cancelled and Nav2 answered before this loop looked
                return self._finish(reply, why_cancelled)
            now = time.monotonic()
            if why_cancelled is None and (self._stop_requested.is_set() or now > deadline):
                # stop() has cancelled already, unless it ran before Nav2 knew the goal: cancel again
                why_cancelled = ("stopped" if self._stop_requested.is_set()
                                 else f"timeout: not there after {config.move_timeout_s:.0f} s")
                why_cancelled += f"; {self._cancel(goal_id)}"
                cancel_deadline = time.monotonic() + config.result_grace_s
            elif now > cancel_deadline:
                return Move(reached=False, pose=self.pose, detail=f"{why_cancelled}; no result within "
                            f"{config.result_grace_s} s of the cancel{self._progress()}")
            time.sleep(self.POLL_S)

    def _finish(self, reply: zenoh.Reply | str, why_cancelled: str | None) -> Move:
        """The Move a get_result reply (or why there is none) makes."""
        prefix = f"{why_cancelled}; " if why_cancelled else ""
        if isinstance(reply, str) or reply.ok is None:
            reason = reply if isinstance(reply, str) else f"get_result error reply {reply.err.payload.to_bytes()[:200]!r}"
            return Move(reached=False, pose=self.pose, detail=f"{prefix}{reason}{self._progress()}")
        result = self.codec.decode_result(reply.ok.payload.to_bytes())
        if result.status == SUCCEEDED and why_cancelled is None:
            return Move(reached=True, pose=self.pose)
        detail = f"{prefix}Nav2 {STATUS_NAMES[result.status]}"
        if result.status == ABORTED:
            detail += (f": error {result.error_code} {result.error_msg!r}" if self.codec.distro != "humble"
                       else " (Humble's result gives no reason; see bt_navigator's log)")
        return Move(reached=result.status == SUCCEEDED, pose=self.pose, detail=detail + self._progress())

    def _progress(self) -> str:
        with self._lock:
            feedback = self._feedback
        if feedback is None:
            return ""
        return (f" ({feedback.distance_remaining:.2f} m remaining by the last feedback, "
                f"{feedback.number_of_recoveries} recoveries)")

    def _cancel(self, goal_id: bytes) -> str:
        """Ask Nav2 to cancel ``goal_id``; what it answered, in words (never raises for a bad answer)."""
        answer = self._request(self.keys["cancel_goal"], self.codec.encode_cancel(goal_id),
                               self.config.request_timeout_s)
        if isinstance(answer, str):
            return f"cancel_goal failed: {answer}"
        try:
            code, _ = self.codec.decode_cancel_response(answer)
        except RosMessageError as exc:
            return f"cancel_goal answer unreadable: {exc}"
        return f"cancel_goal: {CANCEL_RETURN_CODES.get(code, code)}"

    def restore(self, pose: RobotPose, camera_pitch: float) -> None:
        """A real base is where its odometry says: nothing is moved."""

    def stop(self) -> None:
        """Cancel the active goal, if any (safe from another thread while ``move`` waits: the move
        then returns not reached once Nav2 reports the goal CANCELED). Without a goal of ours, Nav2
        is not driving for us and nothing is sent."""
        with self._lock:
            goal_id = self._goal_id
        if goal_id is None:
            return
        self._stop_requested.set()
        outcome = self._cancel(goal_id)
        event(log, logging.INFO, "nav2 goal cancel on stop", id=goal_id.hex(), outcome=outcome)

    def _undeclare(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()

    def close(self) -> None:
        """Cancel the active goal, then undeclare the subscribers (the session stays the caller's)."""
        try:
            self.stop()
        finally:
            self._undeclare()
