"""The simulator as a ROS 2 robot (services/app/sim_ros2.py): its drive by hand, then over a real
router on loopback the messages a ROS 2 robot gives (odometry under Twist, the cmd_vel timeout,
the camera as realsense2_camera's, nothing else), and a short scan through them against the
plain demo."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import shapely

from common.config import TransportConfig
from common.geometry import make_pose, yaw_matrix
from common.messages import RobotPose
from common.transport import open_session
from services.app.launcher import EmbeddedRouter
from services.app.sim_ros2 import (
    CAMERA,
    DriftingDrive,
    SimRos2Robot,
    SimRos2RobotConfig,
    depth_info_topic,
    mount_transforms,
)
from services.capture.backends import SimBackendConfig
from services.capture.ros2.base import Ros2BaseConfig
from services.capture.ros2.bench import Watch
from services.capture.ros2.camera import Ros2Camera, Ros2CameraConfig, TfTree
from services.capture.ros2.messages import (
    decode_camera_info,
    decode_color,
    decode_depth,
    encode_twist,
    ros_key,
)
from sim.odometry import DriftingOdometry, Leg, OdometryModelConfig
from sim.robot import RobotConfig, RobotFreeSpace, robot_camera_pose
from sim.trajectory_metrics import read_truth

SEED = 1_000_011
"""A training room (seeds >= 1,000,000; never the evaluation seeds)."""


# ---------------------------------------------------------------- the drive, by hand


def open_floor(side_m: float = 4.0) -> RobotFreeSpace:
    return RobotFreeSpace(shapely.box(0.0, 0.0, side_m, side_m), {}, radius_m=0.25)


def test_perfect_drive_integrates_the_twist_exactly():
    drive = DriftingDrive(DriftingOdometry(OdometryModelConfig(model="perfect"), 0), RobotPose(1.0, 1.0, math.pi / 2),
                          open_floor())
    for _ in range(50):
        assert drive.step(0.2, 0.0, 0.02)
    assert (drive.odom_pose.x, drive.odom_pose.y) == pytest.approx((1.0, 1.2))
    for _ in range(100):
        drive.step(0.0, 0.5, 0.01)
    assert drive.odom_pose.yaw == pytest.approx(math.pi / 2 + 0.5)
    assert drive.true_pose == drive.odom_pose and drive.distance_m == pytest.approx(0.2)


def test_drifting_drive_strays_as_the_leg_model_says():
    config = OdometryModelConfig(scale_error=0.05, turn_error=0.05, yaw_drift_deg_per_m=3.0)
    drive = DriftingDrive(DriftingOdometry(config, 7), RobotPose(1.0, 2.0, 0.0), open_floor())
    reference, unit = DriftingOdometry(config, 7), Leg(turn=1.0, distance=1.0)
    _, distance_per_m, drift_per_m = reference.true_leg(unit)  # the first motion's errors
    turn_per_rad = reference.true_leg(unit)[0]  # the next motion's
    for _ in range(100):
        drive.step(0.5, 0.0, 0.02)  # 1 m straight by the odometry
    assert (drive.odom_pose.x, drive.odom_pose.y, drive.odom_pose.yaw) == pytest.approx((2.0, 2.0, 0.0))
    # truly an arc distance_per_m metres long whose heading turns by drift_per_m: radius L / theta
    length, theta = distance_per_m, drift_per_m
    assert drive.true_pose.yaw == pytest.approx(theta, abs=1e-9)
    assert drive.true_pose.x == pytest.approx(1.0 + length / theta * math.sin(theta), abs=1e-6)
    assert drive.true_pose.y == pytest.approx(2.0 + length / theta * (1 - math.cos(theta)), abs=1e-6)
    drive.step(0.0, 0.0, 0.02)  # at rest: the next motion is a new leg with its own random errors
    drive.step(0.0, 1.0, 0.5)
    assert drive.odom_pose.yaw == pytest.approx(0.5)
    assert drive.true_pose.yaw == pytest.approx(drift_per_m + 0.5 * turn_per_rad, abs=1e-9)


def test_a_blocked_drive_stands_still_and_says_so():
    drive = DriftingDrive(DriftingOdometry(OdometryModelConfig(model="perfect"), 0), RobotPose(3.0, 2.0, 0.0),
                          open_floor())
    steps = [drive.step(1.0, 0.0, 0.1) for _ in range(10)]
    assert steps[:7] == [True] * 7 and not any(steps[8:])  # the wall is 0.25 m (the radius) off x = 4
    assert drive.odom_pose.x == pytest.approx(3.7) and drive.true_pose == drive.odom_pose
    assert drive.step(0.0, 1.0, 0.1)  # turning in place never collides
    with pytest.raises(ValueError, match="finite velocities"):
        drive.step(math.nan, 0.0, 0.1)


def test_the_mount_on_tf_static_is_the_simulated_camera():
    robot = RobotConfig()
    pose = RobotPose(1.5, -0.5, 0.7)
    tree = TfTree()
    for transform in mount_transforms(robot_camera_pose(RobotPose(), math.radians(15), robot)):
        tree.add(transform, static=True)
    T_odom_base = make_pose(yaw_matrix(pose.yaw), [pose.x, pose.y, 0.0])
    T_odom_cam = T_odom_base @ tree.lookup("base_link", CAMERA.optical_frame)
    np.testing.assert_allclose(T_odom_cam, robot_camera_pose(pose, math.radians(15), robot), atol=1e-8)


def test_config_errors_say_what_was_expected():
    with pytest.raises(ValueError, match="no instance masks"):
        SimRos2RobotConfig(sim=SimBackendConfig(masks=True))
    with pytest.raises(ValueError, match="renderer"):
        SimRos2RobotConfig(sim=SimBackendConfig(renderer="vulkan"))
    with pytest.raises(ValueError, match="camera_hz"):
        SimRos2RobotConfig(camera_hz=0.0)
    with pytest.raises(ValueError, match="ROS name"):
        SimRos2RobotConfig(namespace="bot-1")


# ---------------------------------------------------------------- over Zenoh


@pytest.fixture(scope="module")
def sim_robot(tiny_catalog, tmp_path_factory):
    """A router, the simulated robot (raycast, perfect odometry, a truth log) on it, and a client."""
    truth = tmp_path_factory.mktemp("sim_ros2") / "truth.jsonl"
    router = EmbeddedRouter()
    config = SimRos2RobotConfig(sim=SimBackendConfig(seed=SEED, catalog=str(tiny_catalog.root), renderer="raycast",
                                                     odometry=OdometryModelConfig(model="perfect"),
                                                     truth_log=str(truth)),
                                namespace="/sim", camera_hz=5.0)
    robot = SimRos2Robot(config, TransportConfig(connect=[router.endpoint])).start()
    client = open_session(TransportConfig(connect=[router.endpoint]))
    yield robot, client, truth
    client.close()
    robot.close()
    router.close()


def _drive(client, key: str, linear: float, angular: float, seconds: float,
           then_zero: bool = True) -> tuple[float, float]:
    """Publish a Twist at 20 Hz for ``seconds``: the time.monotonic() of the last one, and how long
    the twist was commanded (first one to the zero one, which a loaded machine's sleeps stretch
    past ``seconds``; to the last one without a zero)."""
    publisher = client.declare_publisher(key)
    try:
        first = time.monotonic()
        end = first + seconds
        while time.monotonic() < end:
            publisher.put(encode_twist(linear, angular))
            last = time.monotonic()
            time.sleep(0.05)
        if then_zero:
            publisher.put(encode_twist(0.0, 0.0))
        return last, time.monotonic() - first if then_zero else last - first
    finally:
        publisher.undeclare()


def test_a_twist_moves_the_odometry_by_its_velocity_times_its_duration(sim_robot):
    robot, client, _ = sim_robot
    odom = Watch(client, ros_key("/sim", Ros2BaseConfig().odom_topic))
    start = odom.first(5.0).pose
    _, turning_s = _drive(client, robot.keys["cmd_vel"], 0.0, 0.5, 1.0)
    _, driving_s = _drive(client, robot.keys["cmd_vel"], 0.25, 0.0, 1.0)
    time.sleep(0.2)
    end = odom.latest().pose
    assert end.yaw - start.yaw == pytest.approx(0.5 * turning_s, abs=0.04)  # 0.5 rad/s, a tick or two of delivery
    moved = math.hypot(end.x - start.x, end.y - start.y)
    assert moved == pytest.approx(0.25 * driving_s, abs=0.02)
    assert math.atan2(end.y - start.y, end.x - start.x) == pytest.approx(end.yaw, abs=0.01)  # straight ahead
    true = robot.drive.true_pose  # perfect odometry: the simulator's pose is the odometry's
    assert (true.x, true.y, true.yaw) == pytest.approx((end.x, end.y, end.yaw), abs=1e-6)
    assert robot.simulator.robot_pose == robot.drive.true_pose
    arrivals = [at for at, _ in odom.samples]
    # ~50 Hz; a loaded machine stretches the publisher's sleeps (38 Hz seen beside a chaos run)
    assert 30 <= (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) <= 55


def test_the_base_stops_on_its_cmd_vel_timeout(sim_robot):
    robot, client, _ = sim_robot
    odom = Watch(client, ros_key("/sim", Ros2BaseConfig().odom_topic))
    odom.first(5.0)
    last, _ = _drive(client, robot.keys["cmd_vel"], 0.0, 0.3, 0.5, then_zero=False)  # then silence
    time.sleep(1.0)
    moving = [at for at, sample in odom.since(last) if sample.angular_rps != 0.0]
    assert moving, "the base never turned"
    assert 0.4 <= moving[-1] - last <= 0.5 + 0.1  # still turning until the 0.5 s timeout, then still
    assert odom.latest().angular_rps == 0.0 and odom.latest().linear_mps == 0.0


def test_the_camera_reads_as_realsense2_cameras_with_the_simulators_k(sim_robot, tmp_path):
    robot, client, truth_log = sim_robot
    heard: dict[str, list[bytes]] = {}
    lock = threading.Lock()

    def on_any(sample) -> None:
        with lock:
            heard.setdefault(str(sample.key_expr), []).append(sample.payload.to_bytes())

    everything = client.declare_subscriber("**", on_any)
    camera = Ros2Camera(Ros2CameraConfig(namespace="/sim"), client)
    try:
        frames = [camera.frame() for _ in range(3)]
        time.sleep(0.5)
    finally:
        camera.close()
        everything.undeclare()
    K = robot.simulator.K
    for frame in frames:
        np.testing.assert_array_equal(frame.K, K)
        assert frame.color.shape == (480, 640, 3) and frame.depth.dtype == np.uint16 and frame.depth_scale == 0.001
        assert 0.5 < np.median(frame.depth[frame.depth > 0]) * 0.001 < 10.0  # a room's depths, in millimetres
    assert np.diff([frame.timestamp_s for frame in frames]).min() > 0.1  # a new stamp each, at ~5 Hz
    # only what a robot publishes goes out: no masks, ids or true pose
    assert set(heard) <= set(robot.keys.values()) - {robot.keys["cmd_vel"]}
    color_info = decode_camera_info(heard[ros_key("/sim", CAMERA.camera_info_topic)][-1])
    depth_info = decode_camera_info(heard[ros_key("/sim", depth_info_topic())][-1])
    for info in (color_info, depth_info):
        np.testing.assert_allclose(info.K, K)
        assert (info.width, info.height, info.frame_id) == (640, 480, CAMERA.optical_frame)
    color = decode_color(heard[ros_key("/sim", CAMERA.color_topic)][-1])
    depth = decode_depth(heard[ros_key("/sim", CAMERA.depth_topic)][-1])
    assert color.frame_id == depth.frame_id == CAMERA.optical_frame
    # each frame's pose by tf is logged verbatim with its truth (what the report's ATE matches on)
    truth = read_truth(truth_log)
    for frame in frames:
        gaps = [np.abs(odometry - frame.T_world_cam).max() for odometry, _ in truth]
        index = int(np.argmin(gaps))
        assert gaps[index] < 1e-6
        np.testing.assert_allclose(truth[index][1], frame.T_world_cam, atol=1e-6)  # perfect odometry


# ---------------------------------------------------------------- a scan through ROS 2 only


@pytest.mark.slow
@pytest.mark.ci
def test_a_short_scan_through_ros2_messages_scores_as_the_plain_demo(tiny_catalog, tmp_path):
    from services.app.scan import DemoConfig, run_demo

    # The same robot both ways: exact odometry (the drift draws differ between the two bases) and
    # the fixed mount's tilt for the look-around, so only the transport differs.
    settings = {"seed": SEED, "max_views": 3, "renderer": "raycast", "catalog": tiny_catalog.root,
                "timeout_s": 300, "odometry_model": "perfect",
                "services": {"planner": {"nbv": {"look_around": {"pitch_deg": RobotConfig().camera_pitch_deg}}}}}
    plain = run_demo(DemoConfig(out=tmp_path / "plain", **settings))
    ros2 = run_demo(DemoConfig(out=tmp_path / "ros2", robot_bridge="ros2", **settings))
    assert ros2["robot_bridge"] == "ros2" and ros2["done_reason"] == plain["done_reason"]
    assert 1 <= ros2["views"] <= 3 and ros2["n_gt"] == plain["n_gt"]
    # The frames are not bit-identical both ways (after view 0 the two memories already differ by
    # a few kB: the ROS 2 camera streams frames plain capture never renders, so the depth noise
    # draws differ), and from the first NBV choice on the two scans part: at 3 views of a 20-object
    # room one other choice moves CA by 0.2 (0.35 against 0.15 seen twice in CI). A broken ROS 2
    # path (garbled frames, wrong poses) costs far more than that.
    for key in ("CA", "PA"):
        assert abs(ros2[key] - plain[key]) <= 0.25, (key, ros2[key], plain[key])
    assert ros2["ATE_views"] == ros2["views"] and ros2["ATE_m"] < 0.15  # its truth log matched every view
    assert (tmp_path / "ros2" / "logs" / "sim-ros2.log").exists()


def test_the_demo_over_ros2_configures_capture_as_a_real_robots(tmp_path):
    from services.app.scan import DemoConfig, deployment_for

    config = DemoConfig(out=tmp_path, seed=SEED, robot_bridge="ros2")
    services = deployment_for(config, tmp_path / "catalog", tmp_path / "scene_spec.json", tmp_path).services
    capture = services["capture"]
    assert (capture["camera"], capture["base"], capture["safety"]) == ("ros2", "ros2", {"require_start": False})
    assert "sim" not in capture  # the simulator is the robot process's, not capture's
    assert services["planner"]["nbv"]["look_around"]["pitch_deg"] == RobotConfig().camera_pitch_deg
    with pytest.raises(ValueError, match="no ROS 2 robot publishes"):
        deployment_for(DemoConfig(robot_bridge="ros2", segmentation="oracle"), tmp_path, tmp_path, tmp_path)
    with pytest.raises(ValueError, match="unknown robot bridge"):
        deployment_for(DemoConfig(robot_bridge="dds"), tmp_path, tmp_path, tmp_path)
