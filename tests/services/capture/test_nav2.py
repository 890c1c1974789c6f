"""The Nav2 base: the NavigateToPose action's CDR as zenoh-bridge-ros2dds carries it, and over a real
router on loopback the fake Nav2 server (tests/support/fake_nav2.py) driven by Nav2Base."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from common.messages import RobotPose
from services.app.launcher import EmbeddedRouter
from services.capture.ros2.messages import RosMessageError
from services.capture.ros2.nav2 import (
    ABORTED,
    NAV2_DISTROS,
    SUCCEEDED,
    Nav2Base,
    Nav2BaseConfig,
    Nav2Codec,
    NavFeedback,
    NavResult,
    action_keys,
)

FAKE_NAV2 = Path(__file__).resolve().parents[2] / "support" / "fake_nav2.py"
GOAL_ID = bytes(range(1, 17))

# ---------------------------------------------------------------- keys and CDR


def test_action_keys_follow_the_bridge_suffixes():
    keys = action_keys("/bot1", "navigate_to_pose")
    assert keys == {part: f"bot1/navigate_to_pose/_action/{part}"
                    for part in ("send_goal", "get_result", "cancel_goal", "feedback", "status")}
    with pytest.raises(ValueError, match="ros topic"):
        action_keys("", "navigate to pose")


def test_send_goal_request_is_the_uuid_then_the_goal_in_little_endian_cdr():
    payload = Nav2Codec("humble").encode_send_goal(GOAL_ID, RobotPose(x=1.5, y=-2.0, yaw=math.pi / 2), "odom")
    assert payload[:4] == b"\x00\x01\x00\x00"  # the encapsulation header the bridge passes on
    assert payload[4:20] == GOAL_ID  # uint8[16], no length prefix (a fixed array), as in the bridge's test
    sec, nanosec, frame_length = struct.unpack_from("<iII", payload, 20)
    assert (sec, nanosec, frame_length) == (0, 0, 5) and payload[32:37] == b"odom\x00"
    x, y, z = struct.unpack_from("<3d", payload, 44)  # Point: body offset 40, the next multiple of 8 after 33
    qx, qy, qz, qw = struct.unpack_from("<4d", payload, 68)
    assert (x, y, z) == (1.5, -2.0, 0.0)
    np.testing.assert_allclose([qx, qy, qz, qw], [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])


@pytest.mark.parametrize("distro", sorted(NAV2_DISTROS))
def test_every_distro_round_trips_requests_results_feedback_and_cancels(distro):
    codec = Nav2Codec(distro)
    goal_id, pose = uuid.uuid4().bytes, RobotPose(x=0.25, y=4.0, yaw=-3.0)
    decoded_id, decoded_pose, frame = codec.decode_send_goal(codec.encode_send_goal(goal_id, pose, "map"))
    assert decoded_id == goal_id and frame == "map"
    assert (decoded_pose.x, decoded_pose.y) == (0.25, 4.0) and decoded_pose.yaw == pytest.approx(-3.0)
    assert codec.decode_send_goal_response(codec.encode_send_goal_response(False, 12.5)) is False
    assert codec.decode_goal_id(codec.encode_goal_id(goal_id)) == goal_id
    result = codec.decode_result(codec.encode_result(NavResult(ABORTED, 206, "blocked")))
    assert result.status == ABORTED
    assert (result.error_code, result.error_msg) == {"humble": (0, ""), "iron": (206, "")}.get(distro, (206, "blocked"))
    feedback = codec.decode_feedback(codec.encode_feedback(NavFeedback(goal_id, pose, 2.5, 3), "map", 7.0))
    assert (feedback.goal_id, feedback.distance_remaining, feedback.number_of_recoveries) == (goal_id, 2.5, 3)
    assert codec.decode_cancel(codec.encode_cancel(None)) is None
    assert codec.decode_cancel(codec.encode_cancel(goal_id)) == goal_id
    assert codec.decode_cancel_response(codec.encode_cancel_response(0, [goal_id])) == (0, [goal_id])


def test_a_wrong_distro_or_bad_bytes_are_a_clear_error():
    jazzy, humble = Nav2Codec("jazzy"), Nav2Codec("humble")
    with pytest.raises(RosMessageError, match="is the robot's Nav2 distribution 'humble'"):
        humble.decode_result(jazzy.encode_result(NavResult(SUCCEEDED)))
    feedback = Nav2Codec("lyrical").encode_feedback(NavFeedback(GOAL_ID, RobotPose(), 1.0, 0), "map", 0.0)
    with pytest.raises(RosMessageError, match="FeedbackMessage"):
        jazzy.decode_feedback(feedback)
    for payload in (b"", b"\x00\x01\x00\x00", b"\x07not cdr", b"\x00\x01\x00\x00" + bytes(1 << 17)):
        with pytest.raises(RosMessageError):
            jazzy.decode_send_goal_response(payload)
    bad_status = bytearray(jazzy.encode_result(NavResult(SUCCEEDED)))
    bad_status[4] = 9
    with pytest.raises(RosMessageError, match="status 9"):
        jazzy.decode_result(bytes(bad_status))
    with pytest.raises(ValueError, match="nav2 distro"):
        Nav2Codec("rolling-ish")
    with pytest.raises(ValueError, match="finite"):
        jazzy.encode_send_goal(GOAL_ID, RobotPose(x=math.nan), "odom")


def test_config_checks():
    with pytest.raises(ValueError, match="move_timeout_s"):
        Nav2BaseConfig(move_timeout_s=0)
    with pytest.raises(ValueError, match="distro"):
        Nav2BaseConfig(distro="foxy")


# ---------------------------------------------------------------- over a loopback router




def start_fake_nav2(router: EmbeddedRouter, *options: str):
    process = subprocess.Popen([sys.executable, str(FAKE_NAV2), "--connect", router.endpoint, "--namespace", "bot",
                                *options])
    return process


def stop_process(process: subprocess.Popen) -> None:
    process.terminate()
    try:
        process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def open_base(client, **config) -> Nav2Base:
    return Nav2Base(Nav2BaseConfig(namespace="bot", connect_timeout_s=15.0, **config), client)


@contextmanager
def base_on_fake_nav2(router: EmbeddedRouter, client, options: tuple[str, ...], **config):
    """A fake Nav2 started with ``options`` and a base on it (``config``), both stopped on exit."""
    process = start_fake_nav2(router, *options)
    try:
        base = open_base(client, **config)
        try:
            yield base
        finally:
            base.close()
    finally:
        stop_process(process)


@pytest.fixture
def nav2(router, client):
    """A jazzy fake Nav2 whose goals in x, y in [2, 3] x [-1, 1] are aborted, and a base on it."""
    options = ("--distro", "jazzy", "--forbidden", "2", "-1", "3", "1", "--speed-mps", "1.5")
    with base_on_fake_nav2(router, client, options, distro="jazzy") as base:
        yield base


def test_two_goals_are_reached_within_a_decimetre(nav2):
    first = nav2.move(np.array([[0.5, 0.5], [1.0, 0.8]]), math.pi / 2, None)
    assert first.reached, first.detail
    assert math.hypot(first.pose.x - 1.0, first.pose.y - 0.8) < 0.1
    assert abs(math.remainder(first.pose.yaw - math.pi / 2, math.tau)) < 0.1
    second = nav2.move(np.array([[0.0, -0.5]]), None, None)
    assert second.reached, second.detail
    assert math.hypot(second.pose.x, second.pose.y + 0.5) < 0.1
    assert nav2.odometry.distance_m == pytest.approx(math.hypot(1.0, 0.8) + math.hypot(1.0, 1.3), abs=0.1)
    assert nav2.odometry.motion_s > 0


def test_an_aborted_goal_is_not_reached_and_says_nav2s_reason(nav2):
    move = nav2.move(np.array([[2.5, 0.0]]), 0.0, None)
    assert not move.reached
    assert "ABORTED" in move.detail and "206" in move.detail and "forbidden region" in move.detail
    assert math.hypot(move.pose.x, move.pose.y) < 0.1  # it never drove
    for waypoints in (np.zeros((0, 2)), np.array([[1.0, math.nan]])):
        with pytest.raises(ValueError, match="waypoints"):
            nav2.move(waypoints, None, None)


def test_a_goal_outside_the_geofence_is_refused_before_anything_is_sent(router, client):
    fence = [[-1, -1], [2, -1], [2, 2], [-1, 2]]
    with base_on_fake_nav2(router, client, ("--distro", "humble"), distro="humble", geofence=fence) as base:
        started = time.monotonic()
        move = base.move(np.array([[1.0, 0.0], [3.0, 0.0]]), None, None)
        assert not move.reached and move.detail == "refused before moving: the goal (3.00, 0.00) is outside the geofence"
        assert time.monotonic() - started < 0.1  # no send_goal round trip
        inside = base.move(np.array([[1.0, 1.0]]), None, None)
        assert inside.reached, inside.detail
    with pytest.raises(ValueError, match="polygon"):
        Nav2BaseConfig(geofence=[[0, 0], [1, 1]])


def test_stop_cancels_the_goal_and_the_move_returns_canceled(nav2):
    threading.Timer(0.4, nav2.stop).start()
    started = time.monotonic()
    move = nav2.move(np.array([[-6.0, 0.0]]), None, None)
    assert time.monotonic() - started < 2.0
    assert not move.reached
    assert move.detail.startswith("stopped; ") and "Nav2 CANCELED" in move.detail, move.detail
    assert "m remaining by the last feedback" in move.detail
    assert 0.2 < -move.pose.x < 3.0  # it drove, then stopped well short of the goal


def test_a_move_timeout_cancels_the_goal(router, client):
    options = ("--distro", "humble", "--speed-mps", "0.2")
    with base_on_fake_nav2(router, client, options, distro="humble", move_timeout_s=0.5) as base:
        move = base.move(np.array([[5.0, 0.0]]), None, None)
    assert not move.reached
    assert "timeout: not there after" in move.detail and "cancel_goal: ERROR_NONE" in move.detail
    assert "Nav2 CANCELED" in move.detail


def test_a_server_that_never_answers_times_out_without_hanging(router, client):
    with base_on_fake_nav2(router, client, ("--mute",), request_timeout_s=0.5) as base:
        started = time.monotonic()
        move = base.move(np.array([[1.0, 0.0]]), None, None)
        elapsed = time.monotonic() - started
    assert not move.reached
    assert "send_goal failed within 0.5 s" in move.detail and "Timeout" in move.detail
    assert "cancel_goal failed" in move.detail
    assert elapsed < 2.5  # send_goal's and cancel_goal's timeouts, nothing more


def test_replies_that_are_not_cdr_raise_a_clear_error(router, client):
    with base_on_fake_nav2(router, client, ("--garbage",)) as base, \
            pytest.raises(RosMessageError, match="SendGoal_Response: not valid CDR"):
        base.move(np.array([[1.0, 0.0]]), None, None)


def test_a_client_of_the_wrong_distro_fails_on_the_result(router, client):
    with base_on_fake_nav2(router, client, ("--distro", "jazzy"), distro="humble") as base, \
            pytest.raises(RosMessageError, match="GetResult_Response.*'humble'"):
        base.move(np.array([[0.3, 0.0]]), None, None)


def test_no_nav2_at_all_is_a_timeout_naming_the_odometry_key(client):
    with pytest.raises(TimeoutError, match="'bot/odom'"):
        Nav2Base(Nav2BaseConfig(namespace="bot", connect_timeout_s=0.3), client)
