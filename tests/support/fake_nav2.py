"""A fake Nav2 NavigateToPose action server, as a process on Zenoh, for the Nav2 base tests.

It serves the keys zenoh-bridge-ros2dds gives a ROS 2 action server (services.capture.ros2.nav2):
queryables ``<ns>/navigate_to_pose/_action/{send_goal,get_result,cancel_goal}`` and the
``feedback`` topic, in the CDR layout of ``--distro``. An accepted goal is driven to in a
straight line at ``--speed-mps`` then turned to at ``--turn-rps``, the pose published as
nav_msgs/Odometry on ``<ns>/odom`` (with the speed it moved at), as tf odom -> base_link on
``<ns>/tf`` and as feedback at ``--hz``; get_result is answered once the goal is terminal: SUCCEEDED, ABORTED (error 206, a reason) when the goal lies in the
``--forbidden`` rectangle, or CANCELED after a cancel_goal. ``--mute`` takes every query and never
answers; ``--garbage`` answers every query with bytes that are not CDR. It exits on SIGTERM/SIGINT
or when its parent dies.

    python tests/support/fake_nav2.py --connect tcp/127.0.0.1:PORT --namespace ns --distro jazzy
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import threading
import time

from common.config import TransportConfig
from common.geometry import make_pose, yaw_matrix
from common.messages import RobotPose
from common.transport import open_session
from services.capture.ros2.messages import (
    OdometrySample,
    RosMessageError,
    StampedTransform,
    encode_odometry,
    encode_tf,
    ros_key,
)
from services.capture.ros2.nav2 import (
    ABORTED,
    CANCELED,
    SUCCEEDED,
    Nav2Codec,
    NavFeedback,
    NavResult,
    action_keys,
)

GOAL_OCCUPIED = 206
"""The error code the fake aborts with (nav2_msgs ComputePathToPose GOAL_OCCUPIED)."""
EXECUTING = 2


class FakeNav2:
    """The server's state: the pose, the goals and the get_result queries waiting on them."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.codec = Nav2Codec(args.distro)
        self.lock = threading.Lock()
        self.pose = RobotPose(x=args.start[0], y=args.start[1], yaw=args.start[2])
        self.goals: dict[bytes, tuple[RobotPose, int, NavResult | None]] = {}
        """goal id -> (goal, status, result once terminal)."""
        self.waiting: dict[bytes, list] = {}
        """goal id -> get_result queries not yet answered."""
        self.held = []
        """Queries taken and never answered (--mute)."""

    def _refuse(self, query) -> bool:
        """Handle --mute and --garbage; True when the query is thereby dealt with."""
        if self.args.mute:
            with self.lock:
                self.held.append(query)
            return True
        if self.args.garbage:
            with query:
                query.reply(query.key_expr, b"\x07not cdr")
            return True
        return False

    def on_send_goal(self, query) -> None:
        if self._refuse(query):
            return
        with query:
            try:
                goal_id, goal, _ = self.codec.decode_send_goal(query.payload.to_bytes())
            except (RosMessageError, AttributeError):
                query.reply_err(b"bad SendGoal request")
                return
            with self.lock:
                for other, (_, status, _) in list(self.goals.items()):  # a new goal ends the running one
                    if status == EXECUTING:
                        self._terminate(other, NavResult(ABORTED, 0, "preempted by a new goal"))
                self.goals[goal_id] = (goal, EXECUTING, None)
                if self._forbidden(goal):
                    self._terminate(goal_id, NavResult(ABORTED, GOAL_OCCUPIED,
                                                       f"goal ({goal.x:.2f}, {goal.y:.2f}) is in a forbidden region"))
            query.reply(query.key_expr, self.codec.encode_send_goal_response(True, time.time()))

    def _forbidden(self, goal: RobotPose) -> bool:
        if not self.args.forbidden:
            return False
        x0, y0, x1, y1 = self.args.forbidden
        return min(x0, x1) <= goal.x <= max(x0, x1) and min(y0, y1) <= goal.y <= max(y0, y1)

    def _terminate(self, goal_id: bytes, result: NavResult) -> None:
        """Under the lock: end ``goal_id`` with ``result`` and answer its waiting get_result queries."""
        goal = self.goals[goal_id][0]
        self.goals[goal_id] = (goal, result.status, result)
        for query in self.waiting.pop(goal_id, []):
            query.reply(query.key_expr, self.codec.encode_result(result))
            query.drop()

    def on_get_result(self, query) -> None:
        if self._refuse(query):
            return
        try:
            goal_id = self.codec.decode_goal_id(query.payload.to_bytes())
        except (RosMessageError, AttributeError):
            with query:
                query.reply_err(b"bad GetResult request")
            return
        with self.lock:
            entry = self.goals.get(goal_id)
            if entry is None or entry[2] is not None:  # unknown goal: STATUS_UNKNOWN at once, as rclcpp does
                with query:
                    query.reply(query.key_expr, self.codec.encode_result(entry[2] if entry else NavResult(0)))
                return
            self.waiting.setdefault(goal_id, []).append(query)

    def on_cancel_goal(self, query) -> None:
        if self._refuse(query):
            return
        with query:
            try:
                goal_id = self.codec.decode_cancel(query.payload.to_bytes())
            except (RosMessageError, AttributeError):
                query.reply_err(b"bad CancelGoal request")
                return
            with self.lock:
                targets = [goal_id] if goal_id is not None else [key for key, entry in self.goals.items()
                                                                 if entry[1] == EXECUTING]
                if goal_id is not None and goal_id not in self.goals:
                    code, canceling = 2, []
                elif goal_id is not None and self.goals[goal_id][1] != EXECUTING:
                    code, canceling = 3, []
                else:
                    code, canceling = 0, targets
                    for target in targets:
                        self._terminate(target, NavResult(CANCELED))
            query.reply(query.key_expr, self.codec.encode_cancel_response(code, canceling))

    def advance(self, dt_s: float) -> bytes | None:
        """Drive toward the executing goal by ``dt_s``; the id of that goal, if any."""
        with self.lock:
            active = [(key, entry[0]) for key, entry in self.goals.items() if entry[1] == EXECUTING]
            if not active:
                return None
            goal_id, goal = active[0]
            dx, dy = goal.x - self.pose.x, goal.y - self.pose.y
            distance, step = math.hypot(dx, dy), self.args.speed_mps * dt_s
            if distance > 1e-3:
                scale = min(1.0, step / distance)
                self.pose = RobotPose(x=self.pose.x + dx * scale, y=self.pose.y + dy * scale,
                                      yaw=math.atan2(dy, dx))
                return goal_id
            turn = math.remainder(goal.yaw - self.pose.yaw, math.tau)
            turn_step = self.args.turn_rps * dt_s
            if abs(turn) > turn_step:
                self.pose = RobotPose(x=goal.x, y=goal.y, yaw=self.pose.yaw + math.copysign(turn_step, turn))
                return goal_id
            self.pose = RobotPose(x=goal.x, y=goal.y, yaw=goal.yaw)
            self._terminate(goal_id, NavResult(SUCCEEDED))
            return goal_id

    def distance_remaining(self, goal_id: bytes) -> float:
        with self.lock:
            goal = self.goals[goal_id][0]
            return math.hypot(goal.x - self.pose.x, goal.y - self.pose.y)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", required=True, help="zenoh endpoint of the router, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--namespace", default="", help="the bridge namespace the keys are under")
    parser.add_argument("--action", default="navigate_to_pose", help="the action name")
    parser.add_argument("--distro", default="jazzy", help="Nav2 distribution whose CDR layout is spoken")
    parser.add_argument("--hz", type=float, default=50.0, help="odometry and feedback rate, Hz")
    parser.add_argument("--speed-mps", type=float, default=1.0, help="driving speed, m/s")
    parser.add_argument("--turn-rps", type=float, default=3.0, help="turning rate at the goal, rad/s")
    parser.add_argument("--forbidden", type=float, nargs=4, metavar=("X0", "Y0", "X1", "Y1"),
                        help="goals inside this rectangle (metres) are aborted")
    parser.add_argument("--start", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "YAW"),
                        help="start pose: metres, metres, radians")
    parser.add_argument("--mute", action="store_true", help="take every query and never answer")
    parser.add_argument("--garbage", action="store_true", help="answer every query with bytes that are not CDR")
    args = parser.parse_args()

    stopping = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stopping.set())
    parent = os.getppid()
    server = FakeNav2(args)
    keys = action_keys(args.namespace, args.action)
    session = open_session(TransportConfig(mode="client", connect=[args.connect]))
    try:
        odom = session.declare_publisher(ros_key(args.namespace, "odom"))
        tf = session.declare_publisher(ros_key(args.namespace, "tf"))
        feedback = session.declare_publisher(keys["feedback"])
        session.declare_queryable(keys["send_goal"], server.on_send_goal)
        session.declare_queryable(keys["get_result"], server.on_get_result)
        session.declare_queryable(keys["cancel_goal"], server.on_cancel_goal)
        period = 1.0 / args.hz
        last = tick = previous_s = time.monotonic()
        with server.lock:
            previous = server.pose
        while not stopping.is_set() and os.getppid() == parent:
            tick += period
            stopping.wait(max(0.0, tick - time.monotonic()))
            now = time.monotonic()
            goal_id = server.advance(now - last)
            last, stamp = now, time.time()
            with server.lock:
                pose = server.pose
            dt_s = max(now - previous_s, 1e-6)
            speed_mps = math.hypot(pose.x - previous.x, pose.y - previous.y) / dt_s
            turn_rps = math.remainder(pose.yaw - previous.yaw, math.tau) / dt_s
            previous, previous_s = pose, now
            odom.put(encode_odometry(OdometrySample(pose=pose, stamp_s=stamp, linear_mps=speed_mps,
                                                    angular_rps=turn_rps)))
            tf.put(encode_tf([StampedTransform("odom", "base_link", make_pose(yaw_matrix(pose.yaw), [pose.x, pose.y, 0.0]),
                                               stamp)]))
            if goal_id is not None:
                feedback.put(server.codec.encode_feedback(
                    NavFeedback(goal_id=goal_id, current_pose=pose, distance_remaining=server.distance_remaining(goal_id),
                                number_of_recoveries=0), "map", stamp))
    finally:
        session.close()


if __name__ == "__main__":
    main()
