"""Operator control and safety: the motion gate by hand, then a real capture driving the fake ROS 2
base, commanded by ``recompose scan ...`` and stopped by an e-stop and by its planner's death."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common import keys
from common.codec import decode
from common.config import DeploymentConfig, TransportConfig, from_dict
from common.geometry import make_pose
from common.messages import NavGoal, NavStatus, RobotPose, ViewDone
from common.transport import Publisher, open_session, wait_alive, zenoh_config
from services.app.operator import NoAnswer, send_command
from services.capture.ros2.bench import TRUE_ODOM_TOPIC, Watch, start_fake_base
from services.capture.ros2.messages import (
    Intrinsics,
    StampedTransform,
    encode_bool,
    encode_camera_info,
    encode_image,
    encode_tf,
    ros_key,
)
from services.capture.safety import MotionGate, SafetyConfig
from services.capture.service import CaptureService

ROOT = Path(__file__).resolve().parents[3]
HEARTBEAT = ROOT / "tests" / "support" / "planner_heartbeat.py"
FAKE_NAV2 = ROOT / "tests" / "support" / "fake_nav2.py"
NS, ROBOT, SCAN = "bot", "r1", "safety"


# ---------------------------------------------------------------- the gate by hand


def test_the_gate_halts_on_the_first_hold_and_opens_only_when_none_is_left():
    halts, changes = [], []
    gate = MotionGate(lambda: halts.append(1), lambda: changes.append(gate.state), ("not started",))
    assert gate.state == "waiting" and gate.holds == ["not started"]
    gate.release("not started")
    assert gate.state == "running" and gate.closures == 0 and not halts
    gate.hold("planner silent")
    gate.hold("paused")
    gate.hold("paused")  # no change: no second halt
    assert gate.holds == ["paused", "planner silent"] and gate.state == "paused"
    assert len(halts) == 2 and gate.closures == 1  # one closure: it was already closed for the pause
    gate.release("paused")
    assert gate.state == "waiting"
    gate.release("planner silent")
    assert gate.state == "running" and changes == ["running", "waiting", "paused", "waiting", "running"]
    with pytest.raises(ValueError, match="hold: expected one of"):
        gate.hold("tired")


def test_a_stop_is_for_good_and_wait_open_returns_at_once_then():
    gate = MotionGate(lambda: None, lambda: None)
    assert gate.wait_open(lambda: False)
    gate.hold("stopped")
    gate.release("stopped")
    assert gate.state == "stopped"
    assert not gate.wait_open(lambda: False)


def test_wait_open_wakes_on_release_and_on_abandon():
    gate = MotionGate(lambda: None, lambda: None, ("paused",))
    threading.Timer(0.2, gate.release, ("paused",)).start()
    started = time.monotonic()
    assert gate.wait_open(lambda: False)
    assert 0.15 < time.monotonic() - started < 1.0
    gate.hold("paused")
    abandon = threading.Event()
    threading.Timer(0.2, abandon.set).start()
    assert not gate.wait_open(abandon.is_set)


def test_rehalt_halts_only_a_leg_under_way_under_a_hold():
    halts = []
    gate = MotionGate(lambda: halts.append(1), lambda: None)
    gate.driving(True)
    gate.rehalt()
    assert halts == []
    gate.hold("paused")
    gate.rehalt()
    gate.driving(False)
    gate.rehalt()
    assert len(halts) == 2  # the hold's, and one again while the leg ran


def test_defaults_follow_the_base():
    assert SafetyConfig().resolved("ros2") == (True, 0.3)
    assert SafetyConfig().resolved("nav2") == (True, 0.3)
    assert SafetyConfig().resolved("sim") == (False, 0.0)
    assert SafetyConfig(require_start=False, planner_timeout_s=0.0).resolved("ros2") == (False, 0.0)
    with pytest.raises(ValueError, match="planner_timeout_s"):
        SafetyConfig(planner_timeout_s=-1.0)


# ---------------------------------------------------------------- a real capture on the fake base

OPTICAL_IN_BASE = make_pose(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [0.1, 0.0, 1.0])
"""A camera 1 m up on the base, looking along its +x (optical z forward, x right, y down)."""


class CameraFeed:
    """realsense2_camera's topics at 10 Hz (a flat grey wall 3 m ahead) and the mount on tf_static."""

    def __init__(self, endpoint: str):
        config = zenoh_config(TransportConfig(connect=[endpoint]))
        config.insert_json5("timestamping/enabled", "true")  # an advanced publisher's cache needs it
        self.session = zenoh.open(config)
        self.static = zenoh.ext.declare_advanced_publisher(self.session, ros_key(NS, "tf_static"),
                                                           cache=zenoh.ext.CacheConfig(max_samples=1))
        self.static.put(encode_tf([StampedTransform("base_link", "camera_color_optical_frame", OPTICAL_IN_BASE, 0.0)]))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._stream, daemon=True)
        self.thread.start()

    def _stream(self) -> None:
        K = np.array([[40.0, 0, 32], [0, 40.0, 24], [0, 0, 1]])
        info = encode_camera_info(Intrinsics(K=K, width=64, height=48, frame_id="camera_color_optical_frame"))
        color = np.full((48, 64, 3), 128, np.uint8)
        depth = np.full((48, 64), 3000, np.uint16)
        while not self.stop.wait(0.1):
            stamp = time.time() - 0.05  # tf for the stamp is in by the time the camera looks it up
            self.session.put(ros_key(NS, "camera/camera/color/camera_info"), info)
            self.session.put(ros_key(NS, "camera/camera/color/image_raw"),
                             encode_image(color, "rgb8", stamp, "camera_color_optical_frame"))
            self.session.put(ros_key(NS, "camera/camera/aligned_depth_to_color/image_raw"),
                             encode_image(depth, "16UC1", stamp, "camera_color_optical_frame"))

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.static.undeclare()
        self.session.close()


class Robot:
    """A fake base process (``base`` ros2: the fake differential drive; nav2: the fake Nav2 server),
    its camera feed, a planner heartbeat process and a capture service in this process (its loop on
    a thread), with watches on what it says."""

    def __init__(self, endpoint: str, tmp_path: Path, base: str = "ros2", as_process: bool = False):
        self.endpoint = endpoint
        if base == "ros2":
            self.base = start_fake_base(endpoint, NS)
            truth_topic = TRUE_ODOM_TOPIC
        else:
            self.base = subprocess.Popen([sys.executable, str(FAKE_NAV2), "--connect", endpoint, "--namespace", NS,
                                          "--speed-mps", "0.3", "--distro", "humble"])
            truth_topic = "odom"  # the fake Nav2 drives exactly where its odometry says
        self.session = open_session(TransportConfig(connect=[endpoint]))
        self.truth = Watch(self.session, ros_key(NS, truth_topic))
        self.statuses = Watch(self.session, keys.topic(ROBOT, keys.NAV_STATUS), decode=lambda p: decode(p, NavStatus))
        self.views = Watch(self.session, keys.topic(ROBOT, keys.VIEW), decode=lambda p: decode(p, ViewDone))
        self.camera = CameraFeed(endpoint)
        self.heartbeat = self.start_heartbeat()
        self.goals = Publisher(self.session, keys.topic(ROBOT, keys.NAV_GOAL), ROBOT, SCAN, control=True)
        self.e_stop = self.session.declare_publisher(ros_key(NS, "e_stop"))
        capture = {"camera": "ros2", "base": base, "checkpoint_dir": str(tmp_path / "state"),
                   "frames_while_moving_m": 0.0, "ros2_camera": {"namespace": NS},
                   "ros2_base": {"namespace": NS, "obstacle_stop_m": 0.0}, "nav2": {"namespace": NS},
                   "ros2_results": {"enabled": False}, "safety": {"e_stop_key": ros_key(NS, "e_stop")}}
        deployment = {"robot": ROBOT, "scan": SCAN, "transport": {"connect": [endpoint]}, "services": {"capture": capture}}
        self.service = self.loop = self.process = None
        if as_process:  # `recompose run capture`, as a robot runs it
            config = tmp_path / "robot.json"
            config.write_text(json.dumps(deployment))
            self.process = subprocess.Popen([sys.executable, "-m", "services.app.cli", "run", "capture", "--config",
                                             str(config)], cwd=ROOT)
        else:
            self.service = CaptureService(from_dict(DeploymentConfig, deployment))
            self.loop = threading.Thread(target=self.service.run_forever, daemon=True)
            self.loop.start()
        assert not wait_alive(self.session, [keys.robot_alive(ROBOT, "capture")], timeout_s=30), "capture never came up"
        deadline = time.monotonic() + 20
        while "planner silent" in self.command("pause").holds:  # until the heartbeat process is up
            assert time.monotonic() < deadline, "no planner heartbeat"
            time.sleep(0.05)
        self.command("resume")

    def start_heartbeat(self) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, str(HEARTBEAT), "--connect", self.endpoint, "--robot", ROBOT,
                                 "--scan", SCAN], cwd=ROOT)

    def command(self, what: str):
        return send_command(self.session, ROBOT, what, "test", timeout_s=5.0)

    def goal(self, iteration: int, x: float) -> None:
        self.goals.put(NavGoal(iteration=iteration, path=np.array([[x, 0.0]]), target=RobotPose(x=x)))

    def speed(self) -> float:
        return abs(self.truth.latest().linear_mps)

    def wait_moving(self, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.speed() < 0.05:
            assert time.monotonic() < deadline, "the base never started to move"
            time.sleep(0.02)

    def stopped_within(self, since: float, timeout_s: float = 2.0) -> float:
        """Seconds from ``since`` until the true velocity read zero."""
        deadline = since + timeout_s
        while time.monotonic() < deadline:
            samples = self.truth.since(since)
            still = next((at for at, sample in samples if sample.linear_mps == 0.0), None)
            if still is not None:
                return still - since
            time.sleep(0.01)
        raise AssertionError(f"the base still moved {timeout_s} s later")

    def view(self, iteration: int, timeout_s: float = 30.0) -> tuple[NavStatus, ViewDone]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            view = next((v for _, v in self.views.since(0) if v.iteration == iteration), None)
            status = next((s for _, s in self.statuses.since(0) if s.iteration == iteration and s.state != "moving"),
                          None)
            if view is not None and status is not None:
                return status, view
            time.sleep(0.05)
        raise AssertionError(f"no ViewDone {iteration} in {timeout_s} s")

    def close(self) -> None:
        if self.service is not None:
            self.service.stop()
            self.loop.join(20)
        for process in (self.process, self.heartbeat, self.base):
            if process is None or process.poll() is not None:
                continue
            process.terminate()
            process.wait(10)
        self.camera.close()
        self.session.close()


@pytest.fixture(params=["ros2"])
def robot(router, tmp_path, request):
    robot = Robot(router.endpoint, tmp_path, request.param)
    yield robot
    robot.close()


both_bases = pytest.mark.parametrize("robot", ["ros2", "nav2"], indirect=True)


def test_no_motion_until_started_then_pause_and_resume_finish_the_goal(robot):
    robot.goal(1, 1.0)
    time.sleep(1.5)
    assert robot.speed() == 0.0 and abs(robot.truth.latest().pose.x) < 0.01, "it moved before the scan was started"
    held = [s for _, s in robot.statuses.since(0) if s.iteration == 1 and s.state == "moving"]
    assert held and held[-1].detail == "held: not started", [s.detail for s in held]
    assert robot.command("start").state == "running"
    robot.wait_moving()
    paused_at = time.monotonic()
    answer = robot.command("pause")
    assert answer.state == "paused" and answer.holds == ["paused"]
    assert robot.stopped_within(paused_at) < 0.5
    x_paused = robot.truth.latest().pose.x
    time.sleep(1.0)
    assert abs(robot.truth.latest().pose.x - x_paused) < 0.02, "it moved while paused"
    assert robot.command("resume").state == "running"
    status, view = robot.view(1)
    assert status.state == "reached", status.detail  # the pause did not fail the goal
    assert math.hypot(view.odom_pose.x - 1.0, view.odom_pose.y) < 0.1


@both_bases
def test_the_e_stop_stops_the_base_and_holds_it_until_released_and_resumed(robot):
    robot.command("start")
    robot.goal(1, 2.0)
    robot.wait_moving()
    pressed = time.monotonic()
    robot.e_stop.put(encode_bool(True))
    assert robot.stopped_within(pressed) < 0.5
    robot.e_stop.put(encode_bool(False))
    time.sleep(1.0)
    assert robot.speed() == 0.0, "a released e-stop alone must not move the base"
    assert robot.command("resume").state == "running"
    robot.wait_moving()
    robot.e_stop.put(b"\x00\x01garbage")  # a bad e-stop message is counted; the robot goes on
    status, _ = robot.view(1)
    assert status.state == "reached", status.detail
    assert robot.service.safety.rejected == 1


@both_bases
def test_the_base_stops_within_half_a_second_of_the_planners_death(robot):
    robot.command("start")
    robot.goal(1, 3.0)
    robot.wait_moving()
    robot.heartbeat.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    robot.heartbeat.wait(5)
    assert robot.stopped_within(killed) < 0.5
    time.sleep(0.8)
    assert robot.speed() == 0.0  # capture holds it: it does not drive on while the planner is silent
    robot.heartbeat = robot.start_heartbeat()  # the planner is back: the goal goes on
    status, _ = robot.view(1, timeout_s=40)
    assert status.state == "reached", status.detail


def test_an_operator_stop_ends_the_goal_where_the_base_stands(robot):
    robot.command("start")
    robot.goal(1, 3.0)
    robot.wait_moving()
    assert robot.command("stop").state == "stopped"
    status, view = robot.view(1)
    assert status.state == "failed" and status.detail == "stopped by the operator"
    assert 0.0 < view.odom_pose.x < 2.5  # it had set off, and stopped well short of 3 m
    assert robot.command("start").state == "stopped", "a stopped scan never moves again"


def test_sigterm_to_a_capture_process_stops_the_base_at_once(router, tmp_path):
    robot = Robot(router.endpoint, tmp_path, as_process=True)
    try:
        robot.command("start")
        robot.goal(1, 3.0)
        robot.wait_moving()
        robot.process.send_signal(signal.SIGTERM)
        sent = time.monotonic()
        assert robot.stopped_within(sent) < 0.5
        assert robot.process.wait(15) == 0
    finally:
        robot.close()


def test_the_scan_cli_answers_with_the_state_and_fails_without_a_capture(robot):
    command = [sys.executable, "-m", "services.app.cli", "scan"]
    ok = subprocess.run([*command, "pause", "--connect", robot.endpoint, "--robot", ROBOT], cwd=ROOT,
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert f"robot {ROBOT}: paused (held: paused, not started)" in ok.stdout
    nobody = subprocess.run([*command, "start", "--connect", robot.endpoint, "--robot", "nobody", "--timeout", "1"],
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert nobody.returncode == 1 and "no capture of robot 'nobody' answered 'start' within 1 s" in nobody.stderr


def test_send_command_without_a_capture_is_no_answer(client):
    with pytest.raises(NoAnswer, match="no capture of robot 'r9'"):
        send_command(client, "r9", "start", timeout_s=0.5)
