"""The ROS 2 base's figures for ``recompose bench robot``: control rate, goal error, watchdog stop.

Setting: an embedded Zenoh router on loopback, the fake differential-drive base of
tests/support/fake_ros2_base.py as a process (odometry at 50 Hz, wheels slipping 1 % and 2 %, a
0.5 s cmd_vel timeout), and :class:`~services.capture.ros2.base.Ros2Base` driving it with the
default config (obstacle stop off: no camera here).

- ``control_hz``: Twist messages per second seen on cmd_vel while a move runs.
- ``goal_error_m``: mean distance, per move, from the fake base's TRUE position after it to where
  the goal truly was from where the move truly began (the goal carried by the drift the odometry
  had at the start): what one move misses, its own slip included.
- ``goal_error_absolute_m``: mean distance from the TRUE position after each move to the goal in
  the odometry frame: the drift of every earlier move added up, as on a robot without localisation
  (the scan's localisation corrects it: docs/localisation.md).
- ``watchdog_stop_ms``: from SIGKILL of a process in the middle of ``Ros2Base.move`` to the first
  odometry reporting zero velocity: the base's cmd_vel timeout, as a robot would stop when its
  controller dies.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from common.config import TransportConfig
from common.transport import open_session
from services.capture.ros2.base import Ros2Base, Ros2BaseConfig
from services.capture.ros2.messages import OdometrySample, decode_odometry, ros_key

FAKE_BASE = Path(__file__).resolve().parents[3] / "tests" / "support" / "fake_ros2_base.py"
"""The fake base process (a source checkout's test support)."""
TRUE_ODOM_TOPIC = "fake_base/true_odom"
"""Where the fake base publishes its true pose (tests/support/fake_ros2_base.py)."""
GOALS = [(1.0, 0.5, 1.0), (0.0, 1.0, math.pi), (-0.5, 0.0, -math.pi / 2), (0.0, 0.0, 0.0)]
"""(x m, y m, final yaw rad) goals driven in turn; quick runs the first two."""


def start_fake_base(endpoint: str, namespace: str, *extra: str) -> subprocess.Popen:
    """The fake base process, connected to ``endpoint`` under ``namespace`` (``extra``: its options)."""
    if not FAKE_BASE.is_file():
        raise FileNotFoundError(f"the ROS 2 base figures need the fake base {FAKE_BASE} (a source checkout)")
    return subprocess.Popen([sys.executable, str(FAKE_BASE), "--connect", endpoint, "--namespace", namespace, *extra])


class Watch:
    """The latest samples of a key, as they arrive (a callback list; for measuring only)."""

    def __init__(self, session: zenoh.Session, key: str, decode=decode_odometry):
        self.samples: list[tuple[float, object]] = []
        """(time.monotonic() at arrival, decoded sample)."""
        self._lock = threading.Lock()
        self._decode = decode
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        decoded = self._decode(sample.payload.to_bytes())
        with self._lock:
            self.samples.append((time.monotonic(), decoded))

    def since(self, start_s: float) -> list[tuple[float, object]]:
        with self._lock:
            return [entry for entry in self.samples if entry[0] >= start_s]

    def latest(self) -> object | None:
        with self._lock:
            return self.samples[-1][1] if self.samples else None

    def first(self, timeout_s: float) -> object:
        """The latest sample, once there is one (TimeoutError after ``timeout_s`` without)."""
        deadline = time.monotonic() + timeout_s
        while (latest := self.latest()) is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing on {self._subscriber.key_expr} in {timeout_s} s")
            time.sleep(0.01)
        return latest


def drive(endpoint: str, namespace: str, waypoints: list[list[float]]) -> None:
    """A controlling process: follow ``waypoints`` with Ros2Base (run by multiprocessing, killed mid-move)."""
    session = open_session(TransportConfig(connect=[endpoint]))
    try:
        base = Ros2Base(Ros2BaseConfig(namespace=namespace, obstacle_stop_m=0.0), session)
        base.move(np.asarray(waypoints, dtype=np.float64), None, None)
    finally:
        session.close()


def watchdog_stop_s(endpoint: str, namespace: str, truth: Watch, timeout_s: float = 15.0) -> float:
    """Seconds from SIGKILL of a controller in mid-move to the fake base's first zero-velocity odometry."""
    start_pose = truth.first(10.0).pose
    far = [[start_pose.x + 20 * math.cos(start_pose.yaw), start_pose.y + 20 * math.sin(start_pose.yaw)]]
    child = mp.get_context("spawn").Process(target=drive, args=(endpoint, namespace, far), daemon=True)
    child.start()
    try:
        deadline = time.monotonic() + timeout_s
        while truth.latest().linear_mps < 0.1:
            if time.monotonic() > deadline or not child.is_alive():
                raise RuntimeError("the controller process never got the fake base moving")
            time.sleep(0.02)
        os.kill(child.pid, signal.SIGKILL)
        killed = time.monotonic()
        while True:
            stopped = [at for at, sample in truth.since(killed) if sample.linear_mps == 0 and sample.angular_rps == 0]
            if stopped:
                return stopped[0] - killed
            if time.monotonic() > killed + 5.0:
                raise RuntimeError("the fake base kept moving 5 s after its controller was killed")
            time.sleep(0.01)
    finally:
        child.join(5)


def _se2(pose) -> np.ndarray:
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return np.array([[c, -s, pose.x], [s, c, pose.y], [0.0, 0.0, 1.0]])


def goal_errors_m(base: Ros2Base, truth: Watch, goal: tuple[float, float, float]) -> tuple[float, float]:
    """(per move, absolute) distances from the fake base's true position after ``base.move`` to
    ``goal`` (see the module docstring)."""
    drift = _se2(truth.latest().pose) @ np.linalg.inv(_se2(base.pose))  # odometry frame -> true, now
    move = base.move(np.array([goal[:2]]), goal[2], None)
    if not move.reached:
        raise RuntimeError(f"the fake base did not reach {goal}: {move.detail}")
    time.sleep(0.1)  # the true pose after the last zero command
    true: OdometrySample = truth.latest()
    carried = drift @ np.array([goal[0], goal[1], 1.0])
    return (math.hypot(true.pose.x - carried[0], true.pose.y - carried[1]),
            math.hypot(true.pose.x - goal[0], true.pose.y - goal[1]))


def base_figures(quick: bool = False) -> dict[str, float]:
    """The figures above; quick drives two goals instead of four."""
    from services.app.launcher import EmbeddedRouter

    namespace = "bench"
    router = EmbeddedRouter()
    fake = start_fake_base(router.endpoint, namespace)
    session = open_session(TransportConfig(connect=[router.endpoint]))
    try:
        truth = Watch(session, ros_key(namespace, TRUE_ODOM_TOPIC))
        commands = Watch(session, ros_key(namespace, "cmd_vel"), decode=bytes)
        base = Ros2Base(Ros2BaseConfig(namespace=namespace, obstacle_stop_m=0.0), session)
        truth.first(5.0)
        errors, rates = [], []
        for goal in GOALS[:2] if quick else GOALS:
            started = time.monotonic()
            errors.append(goal_errors_m(base, truth, goal))
            arrivals = [at for at, _ in commands.since(started)]
            rates.append((len(arrivals) - 1) / (arrivals[-1] - arrivals[0]))
        base.close()
        stop_s = watchdog_stop_s(router.endpoint, namespace, truth)
        per_move, absolute = np.mean(errors, axis=0)
        return {"control_hz": round(float(np.mean(rates)), 1), "goal_error_m": round(float(per_move), 3),
                "goal_error_absolute_m": round(float(absolute), 3), "watchdog_stop_ms": round(stop_s * 1000.0, 1)}
    finally:
        fake.terminate()
        fake.wait(10)
        session.close()
        router.close()
