"""The ROS 2 robot through Zenoh: CDR messages, pure pursuit, the base's checks, and over a real
router on loopback the fake base driven by Ros2Base and Ros2Camera fed like realsense2_camera."""

from __future__ import annotations

import math
import os
import signal
import struct
import threading
import time

import numpy as np
import pytest
import zenoh
import zenoh.ext
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.config import TransportConfig
from common.geometry import camera_pose, make_pose, yaw_matrix
from common.messages import RobotPose
from common.transport import zenoh_config
from services.capture.ros2 import pursuit
from services.capture.ros2.base import (
    Ros2Base,
    Ros2BaseConfig,
    fence_violation,
    inside_polygon,
    nearest_obstacle_m,
)
from services.capture.ros2.bench import TRUE_ODOM_TOPIC, Watch, start_fake_base, watchdog_stop_s
from services.capture.ros2.camera import Ros2Camera, Ros2CameraConfig, TfTree
from services.capture.ros2.messages import (
    CAMERA_INFO,
    IMAGE,
    ODOMETRY,
    TF_MESSAGE,
    TWIST,
    TYPESTORE,
    Intrinsics,
    OdometrySample,
    RosMessageError,
    StampedTransform,
    decode_bool,
    decode_camera_info,
    decode_color,
    decode_depth,
    decode_odometry,
    decode_tf,
    decode_twist,
    encode_bool,
    encode_camera_info,
    encode_image,
    encode_odometry,
    encode_tf,
    encode_twist,
    ros_key,
)

T = TYPESTORE.types


def header(sec: int, nanosec: int, frame_id: str):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                    frame_id=frame_id)


def vector(x=0.0, y=0.0, z=0.0):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def quaternion(x=0.0, y=0.0, z=0.0, w=1.0):
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def rosbags_odometry(x=1.0, y=2.0, qz=math.sin(math.pi / 4), qw=math.cos(math.pi / 4), vx=0.25, wz=-0.5) -> bytes:
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=quaternion(z=qz, w=qw))
    message = T[ODOMETRY](header=header(5, 500_000_000, "odom"), child_frame_id="base_link",
                          pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                          twist=T["geometry_msgs/msg/TwistWithCovariance"](
                              twist=T[TWIST](linear=vector(vx), angular=vector(z=wz)), covariance=np.zeros(36)))
    return bytes(TYPESTORE.serialize_cdr(message, ODOMETRY))


def rosbags_image(encoding: str, height: int, width: int, step: int, data: bytes, bigendian: int = 0) -> bytes:
    message = T[IMAGE](header=header(7, 250_000_000, "camera_color_optical_frame"), height=height, width=width,
                       encoding=encoding, is_bigendian=bigendian, step=step, data=np.frombuffer(data, np.uint8))
    return bytes(TYPESTORE.serialize_cdr(message, IMAGE))


def rosbags_camera_info(k, width=640, height=480, binning=0) -> bytes:
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    message = T[CAMERA_INFO](header=header(1, 0, "camera_color_optical_frame"), height=height, width=width,
                             distortion_model="plumb_bob", d=np.zeros(5), k=np.asarray(k, dtype=np.float64),
                             r=np.eye(3).reshape(9), p=np.zeros(12), binning_x=binning, binning_y=binning, roi=roi)
    return bytes(TYPESTORE.serialize_cdr(message, CAMERA_INFO))


K_640 = np.array([[615.0, 0.0, 320.5], [0.0, 616.0, 240.25], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------- key expressions


def test_ros_key_drops_the_leading_slash_and_prefixes_the_namespace():
    assert ros_key("", "/cmd_vel") == "cmd_vel"
    assert ros_key("/", "odom") == "odom"
    assert ros_key("/bot1", "/tf") == "bot1/tf"
    assert ros_key("bot1/", "camera/camera/color/image_raw") == "bot1/camera/camera/color/image_raw"
    for namespace, topic in [("", ""), ("bot", "/"), ("", "cmd*"), ("", "a/**"), ("", "1st"), ("", "a b")]:
        with pytest.raises(ValueError, match="ros topic"):
            ros_key(namespace, topic)


# ---------------------------------------------------------------- CDR against rosbags' own serialiser


def test_twist_round_trips_with_rosbags():
    message = TYPESTORE.deserialize_cdr(encode_twist(0.25, -0.5), TWIST)
    assert (message.linear.x, message.linear.y, message.angular.z) == (0.25, 0.0, -0.5)
    theirs = bytes(TYPESTORE.serialize_cdr(T[TWIST](linear=vector(1.5), angular=vector(z=2.0)), TWIST))
    assert theirs[:4] == b"\x00\x01\x00\x00" and decode_twist(theirs) == (1.5, 2.0)


def test_odometry_decodes_to_a_planar_pose_and_stamp():
    sample = decode_odometry(rosbags_odometry())
    assert sample.pose.x == 1.0 and sample.pose.y == 2.0
    assert sample.pose.yaw == pytest.approx(math.pi / 2)
    assert sample.stamp_s == pytest.approx(5.5)
    assert (sample.frame_id, sample.child_frame_id, sample.linear_mps, sample.angular_rps) == \
        ("odom", "base_link", 0.25, -0.5)
    ours = TYPESTORE.deserialize_cdr(encode_odometry(OdometrySample(RobotPose(x=-1, y=3, yaw=-math.pi / 2), 12.25)),
                                     ODOMETRY)
    orientation = ours.pose.pose.orientation
    assert (ours.pose.pose.position.x, ours.pose.pose.position.y) == (-1, 3)
    assert (orientation.z, orientation.w) == pytest.approx((-math.sin(math.pi / 4), math.cos(math.pi / 4)))
    assert (ours.header.stamp.sec, ours.header.stamp.nanosec) == (12, 250_000_000)


def test_tf_message_decodes_to_rigid_transforms():
    half = math.pi / 4
    message = T[TF_MESSAGE](transforms=[
        T["geometry_msgs/msg/TransformStamped"](
            header=header(3, 0, "odom"), child_frame_id="base_link",
            transform=T["geometry_msgs/msg/Transform"](translation=vector(1.0), rotation=quaternion(
                z=math.sin(half), w=math.cos(half)))),
        T["geometry_msgs/msg/TransformStamped"](
            header=header(0, 0, "/base_link"), child_frame_id="camera_link",
            transform=T["geometry_msgs/msg/Transform"](translation=vector(0.1, 0.0, 1.0), rotation=quaternion())),
    ])
    transforms = decode_tf(bytes(TYPESTORE.serialize_cdr(message, TF_MESSAGE)))
    assert [(t.parent, t.child, t.stamp_s) for t in transforms] == [("odom", "base_link", 3.0),
                                                                     ("base_link", "camera_link", 0.0)]
    np.testing.assert_allclose(transforms[0].T_parent_child, make_pose(yaw_matrix(math.pi / 2), [1, 0, 0]), atol=1e-12)
    tree = TfTree()
    for transform in transforms:
        tree.add(transform, static=False)
    # base_link's +x (where the camera is 0.1 ahead) is odom's +y after the 90 degree turn
    np.testing.assert_allclose(tree.lookup("odom", "camera_link")[:3, 3], [1.0, 0.1, 1.0], atol=1e-12)
    again = decode_tf(encode_tf(transforms))
    np.testing.assert_allclose(again[1].T_parent_child, transforms[1].T_parent_child)


def test_images_decode_with_row_padding_byte_order_and_encodings():
    bgr_rows = bytes([1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0])  # 2x2 bgr8, step 8 (2 bytes padding)
    color = decode_color(rosbags_image("bgr8", 2, 2, 8, bgr_rows))
    np.testing.assert_array_equal(color.rgb, [[[3, 2, 1], [6, 5, 4]], [[9, 8, 7], [12, 11, 10]]])
    assert (color.stamp_s, color.frame_id) == (7.25, "camera_color_optical_frame")
    depth = decode_depth(rosbags_image("16UC1", 1, 3, 6, struct.pack(">3H", 1000, 0, 65535), bigendian=1))
    np.testing.assert_array_equal(depth.depth, [[1000, 0, 65535]])
    assert depth.depth_scale == 0.001
    metres = decode_depth(rosbags_image("32FC1", 1, 5, 20, struct.pack("<5f", math.nan, 1.5, -1.0, 0.0004, 70.0)))
    np.testing.assert_array_equal(metres.depth, [[0, 1500, 0, 0, 0]])
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    ours = TYPESTORE.deserialize_cdr(encode_image(rgb, "rgb8", 1.0, "cam"), IMAGE)
    assert (ours.height, ours.width, ours.step, ours.encoding) == (2, 3, 9, "rgb8")
    np.testing.assert_array_equal(decode_color(encode_image(rgb, "rgb8", 1.0, "cam")).rgb, rgb)
    with pytest.raises(ValueError, match="expected 2-d uint16"):
        encode_image(np.zeros((2, 2)), "16UC1", 1.0, "cam")
    with pytest.raises(ValueError, match="image encoding"):
        encode_image(rgb, "yuv422", 1.0, "cam")


def test_camera_info_gives_k():
    intrinsics = decode_camera_info(rosbags_camera_info(K_640.reshape(9)))
    np.testing.assert_array_equal(intrinsics.K, K_640)
    assert (intrinsics.width, intrinsics.height, intrinsics.frame_id) == (640, 480, "camera_color_optical_frame")
    ours = TYPESTORE.deserialize_cdr(encode_camera_info(Intrinsics(K=K_640, width=640, height=480)), CAMERA_INFO)
    np.testing.assert_array_equal(ours.k, K_640.reshape(9))
    np.testing.assert_array_equal(ours.p.reshape(3, 4)[:, :3], K_640)


# ---------------------------------------------------------------- bad CDR


DECODERS = [decode_twist, decode_odometry, decode_tf, decode_color, decode_depth, decode_camera_info,
            decode_bool]


@pytest.mark.parametrize("decoder", DECODERS, ids=lambda d: d.__name__)
def test_garbage_truncation_and_oversize_are_message_errors(decoder):
    rng = np.random.default_rng(0)
    for size in (0, 3, 4, 17, 300):
        with pytest.raises(RosMessageError):
            decoder(b"\x00\x01\x00\x00" + rng.integers(0, 256, size).astype(np.uint8).tobytes())
    with pytest.raises(RosMessageError, match="limit"):
        decoder(b"\x00\x01\x00\x00" + bytes(100 << 20))
    with pytest.raises(RosMessageError, match="expected bytes"):
        decoder("not bytes")


def test_every_truncation_of_an_odometry_is_refused():
    payload = rosbags_odometry()
    for cut in range(len(payload) - 4):  # CDR may pad the last 0..3 bytes
        with pytest.raises(RosMessageError):
            decode_odometry(payload[:cut])


def test_wrong_sizes_encodings_and_numbers_are_refused():
    cases = [
        (decode_color, rosbags_image("rgb8", 2, 2, 6, bytes(11)), "data bytes"),
        (decode_color, rosbags_image("rgb8", 2, 2, 5, bytes(10)), "shorter than a row"),
        (decode_color, rosbags_image("rgb8", 0, 2, 6, b""), "outside"),
        (decode_color, rosbags_image("mono8", 1, 1, 1, bytes(1)), "colour encoding"),
        (decode_depth, rosbags_image("rgb8", 1, 1, 3, bytes(3)), "depth encoding"),
        (decode_depth, rosbags_image("16UC1", 1, 1, 2, bytes(2), bigendian=7), "is_bigendian"),
        (decode_camera_info, rosbags_camera_info([0, 0, 320, 0, 600, 240, 0, 0, 1]), "pinhole"),
        (decode_camera_info, rosbags_camera_info([600, 0, 320, 0, 600, 240, 0, 0, 1], width=100), "principal point"),
        (decode_camera_info, rosbags_camera_info([600, 0, 320, 0, math.nan, 240, 0, 0, 1]), "not finite"),
        (decode_camera_info, rosbags_camera_info(K_640.reshape(9), binning=2), "binning"),
        (decode_odometry, rosbags_odometry(x=math.nan), "not finite"),
        (decode_odometry, rosbags_odometry(vx=math.inf), "not finite"),
        (decode_odometry, rosbags_odometry(qz=0.0, qw=0.0), "norm"),
        (decode_twist, bytes(TYPESTORE.serialize_cdr(T[TWIST](linear=vector(math.nan), angular=vector()), TWIST)),
         "not finite"),
        (decode_tf, encode_tf([StampedTransform("odom", "odom", np.eye(4), 0.0)]), "distinct"),
    ]
    for decoder, payload, message in cases:
        with pytest.raises(RosMessageError, match=message):
            decoder(payload)


VALID = {decode_twist: encode_twist(0.1, 0.2), decode_odometry: rosbags_odometry(),
         decode_tf: encode_tf([StampedTransform("odom", "base_link", np.eye(4), 1.0)]),
         decode_color: encode_image(np.zeros((4, 4, 3), np.uint8), "bgr8", 1.0, "c"),
         decode_depth: encode_image(np.ones((4, 4), np.uint16), "16UC1", 1.0, "c"),
         decode_camera_info: encode_camera_info(Intrinsics(K=K_640, width=640, height=480)),
         decode_bool: encode_bool(True)}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(decoder=st.sampled_from(DECODERS), data=st.data())
def test_fuzzed_payloads_decode_or_raise_message_errors_only(decoder, data):
    valid = VALID[decoder]
    kind = data.draw(st.sampled_from(["random", "headed", "mutated"]))
    if kind == "random":
        payload = data.draw(st.binary(max_size=2048))
    elif kind == "headed":
        payload = b"\x00\x01\x00\x00" + data.draw(st.binary(max_size=2048))
    else:
        edits = data.draw(st.lists(st.tuples(st.integers(0, len(valid) - 1), st.integers(0, 255)), min_size=1,
                                   max_size=8))
        mutable = bytearray(valid)
        for index, value in edits:
            mutable[index] = value
        payload = bytes(mutable[:data.draw(st.integers(0, len(mutable)))])
    try:
        decoder(payload)
    except RosMessageError:
        pass


# ---------------------------------------------------------------- pure pursuit


def drive(path, final_yaw, start=RobotPose(), config=pursuit.PursuitConfig(), slip=1.0, dt=0.05, limit_s=60.0):
    """Follow ``path`` on a simulated unicycle that makes ``slip`` of each command; (pose, commands)."""
    state = pursuit.start(np.asarray(path, dtype=np.float64), start, final_yaw)
    pose, commands = start, [pursuit.Command()]
    for _ in range(int(limit_s / dt)):
        state, command = pursuit.step(state, pose, dt, config)
        commands.append(command)
        if state.phase == "done":
            return pose, commands
        heading = pose.yaw + command.angular_rps * slip * dt / 2
        pose = RobotPose(x=pose.x + command.linear_mps * slip * math.cos(heading) * dt,
                         y=pose.y + command.linear_mps * slip * math.sin(heading) * dt,
                         yaw=pose.yaw + command.angular_rps * slip * dt)
    raise AssertionError(f"not done after {limit_s} s, at {pose}")


@pytest.mark.parametrize("path, final_yaw, slip", [
    ([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], math.pi, 1.0),
    ([[2.0, 0.0]], None, 1.0),
    ([[-1.0, 0.0]], 0.0, 1.0),
    ([[0.5, -0.5], [1.5, 0.5]], -math.pi / 2, 0.85),
], ids=["u-turn-path", "straight", "goal-behind", "slipping-wheels"])
def test_pursuit_reaches_the_goal_and_yaw_within_the_limits(path, final_yaw, slip):
    config = pursuit.PursuitConfig()
    pose, commands = drive(path, final_yaw, config=config, slip=slip)
    assert math.hypot(pose.x - path[-1][0], pose.y - path[-1][1]) <= config.goal_tolerance_m
    if final_yaw is not None:
        assert abs(math.remainder(pose.yaw - final_yaw, math.tau)) <= math.radians(config.yaw_tolerance_deg)
    linear = np.array([c.linear_mps for c in commands])
    angular = np.array([c.angular_rps for c in commands])
    assert commands[-1] == pursuit.Command()
    assert linear.min() >= 0 and linear.max() <= config.max_linear_mps + 1e-12
    assert np.abs(angular).max() <= config.max_angular_rps + 1e-12
    assert np.abs(np.diff(linear)).max() <= config.max_linear_accel_mps2 * 0.05 + 1e-12
    assert np.abs(np.diff(angular)).max() <= config.max_angular_accel_rps2 * 0.05 + 1e-12
    assert linear.max() == pytest.approx(config.max_linear_mps)  # it does cruise at the limit


def test_pursuit_turns_in_place_toward_a_goal_behind_it():
    state = pursuit.start(np.array([[-1.0, 0.0]]), RobotPose(), None)
    for _ in range(5):
        state, command = pursuit.step(state, RobotPose(), 0.05, pursuit.PursuitConfig())
        assert command.linear_mps == 0 and command.angular_rps != 0


def test_pursuit_rejects_bad_input():
    with pytest.raises(ValueError, match="lookahead_m"):
        pursuit.PursuitConfig(lookahead_m=0)
    with pytest.raises(ValueError, match="finite"):
        pursuit.start(np.array([[math.nan, 0.0]]), RobotPose(), None)
    with pytest.raises(ValueError, match="dt_s"):
        pursuit.step(pursuit.start(np.zeros((1, 2)), RobotPose(), None), RobotPose(), 0.0, pursuit.PursuitConfig())


# ---------------------------------------------------------------- geofence and obstacles

U_FENCE = np.array([[0, 0], [3, 0], [3, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3]], dtype=np.float64)
"""A U: two arms (x 0..1 and 2..3) joined along y 0..1."""


def test_inside_polygon_and_fence_violation_by_hand():
    np.testing.assert_array_equal(inside_polygon([[0.5, 2.0], [1.5, 2.0], [2.5, 0.5], [4, 0]], U_FENCE),
                                  [True, False, True, False])
    assert fence_violation(np.array([[0.5, 0.5], [2.5, 0.5], [2.5, 2.5]]), U_FENCE) is None
    assert "waypoint 0" in fence_violation(np.array([[0.5, 0.5], [1.5, 2.0]]), U_FENCE)
    assert "the start" in fence_violation(np.array([[1.5, 2.0], [0.5, 0.5]]), U_FENCE)
    # both ends inside, but the leg cuts across the U's gap
    assert "crosses" in fence_violation(np.array([[0.5, 2.5], [2.5, 2.5]]), U_FENCE)


def test_nearest_obstacle_ahead_on_a_hand_made_depth_image():
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    T_base_cam = camera_pose(np.array([0.1, 0.0, 0.5]), 0.0, 0.0)  # 10 cm ahead, 50 cm up, level
    depth = np.full((100, 100), 3.0)  # a wall 3 m in front of the camera
    rows = np.arange(80, 100)
    depth[80:, :] = (50.0 / (rows - 50.0))[:, None]  # the floor: every point at height 0
    depth[45:56, 45:56] = 0.8  # a box in front, at the camera's height
    depth[45:56, 96:] = 0.5  # nearer, but 0.23 m or more to the right: outside a 0.45 m corridor
    depth[10:20, 45:56] = 0.6  # nearer, but 0.69 m up or more: clears a 0.6 m robot
    depth[0:5, 0:5] = 0.0  # no depth
    args = dict(width_m=0.45, min_height_m=0.05, max_height_m=0.6)
    assert nearest_obstacle_m(depth, K, T_base_cam, **args) == pytest.approx(0.9)
    assert nearest_obstacle_m(depth, K, T_base_cam, stride=5, **args) == pytest.approx(0.9)
    depth[45:56, 45:56] = 3.0
    assert nearest_obstacle_m(depth, K, T_base_cam, **args) == pytest.approx(3.1)
    assert nearest_obstacle_m(np.zeros((10, 10)), K, T_base_cam, **args) == math.inf
    with pytest.raises(ValueError, match=r"expected \(H, W\)"):
        nearest_obstacle_m(np.zeros(10), K, T_base_cam, **args)


def test_tf_tree_interpolates_and_says_what_is_missing():
    tree = TfTree()
    tree.add(StampedTransform("odom", "base_link", np.eye(4), 10.0), static=False)
    tree.add(StampedTransform("odom", "base_link", make_pose(yaw_matrix(math.pi / 2), [1.0, 0, 0]), 11.0), static=False)
    tree.add(StampedTransform("base_link", "camera_link", make_pose(np.eye(3), [0.0, 0, 1.0]), 0.0), static=True)
    np.testing.assert_allclose(tree.lookup("odom", "camera_link", 10.5),
                               make_pose(yaw_matrix(math.pi / 4), [0.5, 0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(tree.lookup("camera_link", "odom", 11.05, tolerance_s=0.1),
                               np.linalg.inv(make_pose(yaw_matrix(math.pi / 2), [1.0, 0, 1.0])), atol=1e-12)
    with pytest.raises(LookupError, match="before the frame"):
        tree.lookup("odom", "camera_link", 12.0, tolerance_s=0.1)
    with pytest.raises(LookupError, match="older than"):
        tree.lookup("odom", "camera_link", 9.0)
    with pytest.raises(LookupError, match="no tf path"):
        tree.lookup("map", "camera_link")


# ---------------------------------------------------------------- over Zenoh: the camera

OPTICAL_IN_LINK = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
"""realsense2_camera's camera_link -> camera_color_optical_frame rotation (optical z = link x)."""




def test_ros2_camera_pairs_images_with_k_and_the_tf_pose(router, client):
    config = zenoh_config(TransportConfig(connect=[router.endpoint]))
    config.insert_json5("timestamping/enabled", "true")  # an advanced publisher's cache needs it (the bridge has it)
    with zenoh.open(config) as publisher:
        static = zenoh.ext.declare_advanced_publisher(publisher, "bot/tf_static",
                                                      cache=zenoh.ext.CacheConfig(max_samples=1))
        static.put(encode_tf([StampedTransform("base_link", "camera_link", make_pose(np.eye(3), [0.1, 0, 1.0]), 0.0),
                              StampedTransform("camera_link", "camera_color_optical_frame", OPTICAL_IN_LINK, 0.0)]))
        time.sleep(0.2)  # the static transforms are out before the camera subscribes: it must ask for them
        camera = Ros2Camera(Ros2CameraConfig(namespace="/bot", timeout_s=1.5), client)
        heard: list[tuple] = []
        camera.add_depth_listener(lambda depth, scale, K: heard.append((depth.shape, scale, K[0, 0])))
        rng = np.random.default_rng(1)
        bgr = rng.integers(0, 256, (48, 64, 3)).astype(np.uint8)
        depth = rng.integers(0, 5000, (48, 64)).astype(np.uint16)
        K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
        messages = [
            ("bot/tf", encode_tf([StampedTransform("odom", "base_link", make_pose(np.eye(3), [1.0, 0, 0]), 100.0)])),
            ("bot/tf", encode_tf([StampedTransform("odom", "base_link", make_pose(yaw_matrix(0.2), [1.2, 0, 0]),
                                                   100.2)])),
            ("bot/camera/camera/color/camera_info", encode_camera_info(
                Intrinsics(K=K, width=64, height=48, frame_id="camera_color_optical_frame"))),
            ("bot/camera/camera/color/image_raw", encode_image(bgr, "bgr8", 100.1, "camera_color_optical_frame")),
            ("bot/camera/camera/aligned_depth_to_color/image_raw",
             encode_image(depth, "16UC1", 100.105, "camera_color_optical_frame")),
        ]
        stop = threading.Event()

        def stream():  # as a live driver does: the same messages again until the test is done
            while not stop.is_set():
                for key, payload in messages:
                    publisher.put(key, payload)
                stop.wait(0.05)

        feeder = threading.Thread(target=stream, daemon=True)
        feeder.start()
        try:
            frame = camera.frame()
            with pytest.raises(TimeoutError, match="no new colour and depth"):
                camera.frame()  # the same images again are not a new frame
        finally:
            stop.set()
            feeder.join()
            camera.close()
    np.testing.assert_array_equal(frame.color, bgr[..., ::-1])
    np.testing.assert_array_equal(frame.depth, depth)
    np.testing.assert_array_equal(frame.K, K)
    assert frame.depth_scale == 0.001 and frame.timestamp_s == pytest.approx(100.1)
    # odom -> base_link halfway between its two samples, then the 10 cm / 1 m mount, looking along base +x
    expected = camera_pose(np.array([1.1 + 0.1 * math.cos(0.1), 0.1 * math.sin(0.1), 1.0]), 0.1, 0.0)
    np.testing.assert_allclose(frame.T_world_cam, expected, atol=1e-9)
    assert heard and heard[0] == ((48, 64), 0.001, 60.0)


def test_ros2_camera_timeout_names_the_missing_topics(client):
    camera = Ros2Camera(Ros2CameraConfig(timeout_s=0.3), client)
    try:
        with pytest.raises(TimeoutError, match="nothing usable on camera/camera/color/image_raw, "
                                               "camera/camera/aligned_depth_to_color/image_raw"):
            camera.frame()
    finally:
        camera.close()


# ---------------------------------------------------------------- over Zenoh: the base and the fake base


@pytest.fixture
def robot(router, client):
    """A fake base process under namespace ``fake``, with watches of its true odometry and of cmd_vel."""
    process = start_fake_base(router.endpoint, "fake")
    truth = Watch(client, ros_key("fake", TRUE_ODOM_TOPIC))
    commands = Watch(client, ros_key("fake", "cmd_vel"), decode=decode_twist)
    yield router, client, process, truth, commands
    process.terminate()
    process.wait(10)


def test_a_path_outside_the_geofence_is_refused_before_moving(robot):
    _, client, _, _, commands = robot
    base = Ros2Base(Ros2BaseConfig(namespace="fake", geofence=[[-1, -1], [1, -1], [1, 1], [-1, 1]]), client)
    try:
        started = time.monotonic()
        move = base.move(np.array([[0.5, 0.0], [3.0, 0.0]]), None, None)
        time.sleep(0.3)
        assert not move.reached and move.detail == "refused before moving: waypoint 1 (3.00, 0.00) is outside the geofence"
        assert commands.since(started) == []
    finally:
        base.close()


def test_the_obstacle_stop_needs_fresh_depth_and_stops_before_an_obstacle(robot):
    _, client, _, truth, commands = robot
    base = Ros2Base(Ros2BaseConfig(namespace="fake"), client)
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    T_base_cam = camera_pose(np.array([0.0, 0.0, 0.5]), 0.0, 0.0)
    try:
        started = time.monotonic()
        blind = base.move(np.array([[2.0, 0.0]]), None, None)
        assert not blind.reached and blind.detail.startswith("no depth frame for the obstacle stop")
        assert all(command == (0.0, 0.0) for _, command in commands.since(started))

        wall = {"distance": 3.0}
        stop = threading.Event()

        def camera():  # a wall ahead that comes to 0.3 m after 0.8 s
            opened = time.monotonic()
            while not stop.is_set():
                if time.monotonic() - opened > 0.8:
                    wall["distance"] = 0.3
                base.observe_depth(np.full((100, 100), wall["distance"] * 1000), 0.001, K, T_base_cam)
                stop.wait(0.03)

        feeder = threading.Thread(target=camera, daemon=True)
        start_x = truth.latest().pose.x
        base.observe_depth(np.full((100, 100), 3000.0), 0.001, K, T_base_cam)  # a clear view before it starts
        feeder.start()
        try:
            move = base.move(np.array([[2.0, 0.0]]), None, None)
        finally:
            stop.set()
            feeder.join()
        assert not move.reached and move.detail == "obstacle 0.30 m ahead (stop distance 0.4 m)"
        time.sleep(0.2)
        assert truth.latest().pose.x - start_x > 0.05  # it had been moving
        assert truth.latest().linear_mps == 0.0  # and it stopped
    finally:
        base.close()


def test_lost_odometry_stops_the_move(robot):
    _, client, process, _, _ = robot
    base = Ros2Base(Ros2BaseConfig(namespace="fake", obstacle_stop_m=0.0), client)
    result = {}
    mover = threading.Thread(target=lambda: result.update(move=base.move(np.array([[3.0, 0.0]]), None, None)))
    try:
        mover.start()
        time.sleep(0.5)
        os.kill(process.pid, signal.SIGSTOP)  # the base's computer freezes: no odometry
        paused = time.monotonic()
        mover.join(5)
        assert time.monotonic() - paused < base.config.odom_timeout_s + 0.3
        assert not result["move"].reached and result["move"].detail.startswith("lost odometry")
    finally:
        os.kill(process.pid, signal.SIGCONT)
        mover.join(5)
        base.close()


def test_the_base_stops_within_its_cmd_vel_timeout_when_the_controller_is_killed(robot):
    router, _, _, truth, _ = robot
    stop_s = watchdog_stop_s(router.endpoint, "fake", truth)
    assert 0.3 < stop_s <= 0.5 + 0.1  # the 0.5 s timeout after the last command, + odometry period and delivery


def test_no_odometry_is_a_clear_error(client):
    with pytest.raises(TimeoutError, match="no nav_msgs/Odometry on 'nobody/odom'"):
        Ros2Base(Ros2BaseConfig(namespace="nobody", connect_timeout_s=0.3), client)


@pytest.mark.slow
def test_ros2_base_drives_the_fake_base_to_two_goals(robot):
    _, client, _, truth, commands = robot
    base = Ros2Base(Ros2BaseConfig(namespace="fake", obstacle_stop_m=0.0), client)
    try:
        for goal, yaw in [((1.0, 0.5), 1.0), ((0.0, 1.0), math.pi)]:
            started = time.monotonic()
            move = base.move(np.array([goal]), yaw, None)
            time.sleep(0.1)
            true = truth.latest().pose
            assert move.reached, move.detail
            assert math.hypot(move.pose.x - goal[0], move.pose.y - goal[1]) <= base.config.pursuit.goal_tolerance_m
            assert math.hypot(true.x - goal[0], true.y - goal[1]) <= 0.1
            arrivals = np.array([at for at, _ in commands.since(started)])
            assert 18.0 <= (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) <= 21.0
        assert base.odometry.distance_m > 2.0 and base.odometry.motion_s > 5.0
    finally:
        base.close()
