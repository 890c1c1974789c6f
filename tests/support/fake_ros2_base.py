"""A fake ROS 2 differential-drive base, as a process on Zenoh, for the ROS 2 base tests and bench.

It behaves as a base behind zenoh-bridge-ros2dds: it takes geometry_msgs/Twist CDR on
``<namespace>/cmd_vel`` and publishes nav_msgs/Odometry CDR on ``<namespace>/odom`` at
``--odom-hz``, and the same pose as tf odom -> base_link on ``<namespace>/tf`` (as
diff_drive_controller does with ``enable_odom_tf``). The commanded (v, w) is split into wheel speeds over ``--wheel-base``; each wheel
really moves ``(1 - slip)`` of what it was told (``--slip-left``, ``--slip-right``), while its
encoder counts what it was told, so the odometry drifts from the truth as a real base's does. A
command older than ``--cmd-timeout-s`` (0.5 s, ros2_controllers' diff_drive_controller default)
stops it. Test only: the TRUE pose and velocity go out as nav_msgs/Odometry on
``<namespace>/fake_base/true_odom``. It exits on SIGTERM/SIGINT or when its parent dies.

    python tests/support/fake_ros2_base.py --connect tcp/127.0.0.1:PORT --namespace ns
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
from services.capture.ros2.bench import TRUE_ODOM_TOPIC
from services.capture.ros2.messages import (
    OdometrySample,
    RosMessageError,
    StampedTransform,
    decode_twist,
    encode_odometry,
    encode_tf,
    ros_key,
)


def integrate(pose: RobotPose, linear_mps: float, angular_rps: float, dt_s: float) -> RobotPose:
    """The unicycle's pose after ``dt_s`` at constant (v, w), midpoint heading."""
    heading = pose.yaw + angular_rps * dt_s / 2
    return RobotPose(x=pose.x + linear_mps * math.cos(heading) * dt_s,
                     y=pose.y + linear_mps * math.sin(heading) * dt_s,
                     yaw=math.remainder(pose.yaw + angular_rps * dt_s, math.tau))


def slipped(linear_mps: float, angular_rps: float, wheel_base_m: float, slip_left: float,
            slip_right: float) -> tuple[float, float]:
    """The (v, w) a differential drive really makes of a command when its wheels slip."""
    left = (linear_mps - angular_rps * wheel_base_m / 2) * (1 - slip_left)
    right = (linear_mps + angular_rps * wheel_base_m / 2) * (1 - slip_right)
    return (left + right) / 2, (right - left) / wheel_base_m


class FakeBase:
    """The base's state: the last command, the encoder pose and the true pose."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.lock = threading.Lock()
        self.command = (0.0, 0.0)
        self.command_s = -math.inf
        self.rejected = 0
        start = RobotPose(x=args.start[0], y=args.start[1], yaw=args.start[2])
        self.odom_pose, self.true_pose = start, start

    def on_cmd_vel(self, sample) -> None:
        try:
            command = decode_twist(sample.payload.to_bytes())
        except RosMessageError:
            with self.lock:
                self.rejected += 1
            return
        with self.lock:
            self.command, self.command_s = command, time.monotonic()

    def advance(self, dt_s: float) -> tuple[tuple[float, float], tuple[float, float]]:
        """Move by ``dt_s``; the (commanded, true) velocities it moved at."""
        with self.lock:
            fresh = time.monotonic() - self.command_s <= self.args.cmd_timeout_s
            commanded = self.command if fresh else (0.0, 0.0)
        true = slipped(*commanded, self.args.wheel_base_m, self.args.slip_left, self.args.slip_right)
        self.odom_pose = integrate(self.odom_pose, *commanded, dt_s)
        self.true_pose = integrate(self.true_pose, *true, dt_s)
        return commanded, true


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", required=True, help="zenoh endpoint of the router, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--namespace", default="", help="the bridge namespace the keys are under")
    parser.add_argument("--odom-hz", type=float, default=50.0, help="odometry rate, Hz")
    parser.add_argument("--cmd-timeout-s", type=float, default=0.5, help="stop after this long without cmd_vel, s")
    parser.add_argument("--wheel-base-m", type=float, default=0.3, help="distance between the wheels, m")
    parser.add_argument("--slip-left", type=float, default=0.01, help="fraction of the left wheel's motion lost")
    parser.add_argument("--slip-right", type=float, default=0.02, help="fraction of the right wheel's motion lost")
    parser.add_argument("--start", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "YAW"),
                        help="start pose: metres, metres, radians")
    args = parser.parse_args()

    stopping = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stopping.set())
    parent = os.getppid()
    base = FakeBase(args)
    session = open_session(TransportConfig(mode="client", connect=[args.connect]))
    try:
        odom = session.declare_publisher(ros_key(args.namespace, "odom"))
        truth = session.declare_publisher(ros_key(args.namespace, TRUE_ODOM_TOPIC))
        tf = session.declare_publisher(ros_key(args.namespace, "tf"))
        session.declare_subscriber(ros_key(args.namespace, "cmd_vel"), base.on_cmd_vel)
        period = 1.0 / args.odom_hz
        last = tick = time.monotonic()
        while not stopping.is_set() and os.getppid() == parent:
            tick += period
            stopping.wait(max(0.0, tick - time.monotonic()))
            now = time.monotonic()
            commanded, true = base.advance(now - last)
            last, stamp = now, time.time()
            odom.put(encode_odometry(OdometrySample(pose=base.odom_pose, stamp_s=stamp, linear_mps=commanded[0],
                                                    angular_rps=commanded[1])))
            truth.put(encode_odometry(OdometrySample(pose=base.true_pose, stamp_s=stamp, linear_mps=true[0],
                                                     angular_rps=true[1])))
            pose = base.odom_pose
            tf.put(encode_tf([StampedTransform("odom", "base_link", make_pose(yaw_matrix(pose.yaw), [pose.x, pose.y, 0.0]),
                                               stamp)]))
    finally:
        session.close()


if __name__ == "__main__":
    main()
