"""The capture service: path resampling, and NavGoals over Zenoh yielding frames and a ViewDone."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from common import keys
from common.codec import decode
from common.config import DeploymentConfig, TransportConfig
from common.messages import NavGoal, NavStatus, RGBDFrame, RobotPose, ViewDone
from common.transport import Bus, Publisher, open_session
from services.app.launcher import ServiceSpec, Stack
from services.capture.backends import SimBackend, SimBackendConfig
from services.capture.service import resample_path, turn_steps


def test_resample_path_splits_by_distance():
    chunks = resample_path(np.array([[2.0, 0.0], [2.0, 1.0]]), np.array([0.0, 0.0]), 1.0)
    ends = np.array([c[-1] for c in chunks])
    np.testing.assert_allclose(ends, [[1, 0], [2, 0], [2, 1]], atol=1e-9)
    assert resample_path(np.array([[1.0, 0.0]]), np.zeros(2), 0.0)[0].shape == (1, 2)


def test_turn_steps_go_the_shorter_way_round_in_equal_steps():
    np.testing.assert_allclose(turn_steps(0.0, np.radians(100), 45.0), np.radians([100 / 3, 200 / 3]))
    # from 170° to -170° is 20° to the left, within a step; -170° to 100° is 90° to the right
    assert turn_steps(np.radians(170), np.radians(-170), 45.0) == []
    np.testing.assert_allclose(turn_steps(np.radians(-170), np.radians(100), 45.0), [np.radians(-215)])
    assert turn_steps(0.0, np.radians(180), 0.0) == [] and turn_steps(0.0, np.radians(45), 45.0) == []


@pytest.fixture(scope="module")
def small_room(tiny_catalog, tmp_path_factory):
    from sim.rooms import generate_room

    spec = generate_room(3, tiny_catalog, split="test")
    path = tmp_path_factory.mktemp("room") / "room.json"
    spec.save(path)
    return spec, path


def _collect(bus, want_view: int, timeout_s: float = 60.0):
    """Deliveries until ViewDone ``want_view``, its final NavStatus and its last frame have all
    arrived: each topic has its own pump, so they may reach the inbox in any order."""
    frames, statuses, views = [], [], []
    deadline = time.monotonic() + timeout_s

    def done() -> bool:
        view = next((v for v in views if v.iteration == want_view), None)
        return (view is not None and any(f.header.seq == view.last_seq for f in frames)
                and any(s.iteration == want_view and s.state != "moving" for s in statuses))

    while time.monotonic() < deadline and not done():
        delivery = bus.inbox.get(timeout=0.5)
        if delivery is None:
            continue
        kind = delivery.route
        if kind == "frame":
            frames.append(decode(delivery.payload, RGBDFrame))
        elif kind == "status":
            statuses.append(decode(delivery.payload, NavStatus))
        else:
            views.append(decode(delivery.payload, ViewDone))
    return frames, statuses, views


def _watch_capture(stack):
    """A session on the stack's router with a bus subscribed to capture's frames, statuses and views."""
    session = open_session(TransportConfig(connect=[stack.router.endpoint]))
    bus = Bus(session, "r1", "s1")
    bus.subscribe(keys.topic("r1", keys.RGBD), "frame", capacity=8)
    bus.subscribe(keys.topic("r1", keys.NAV_STATUS), "status")
    bus.subscribe(keys.topic("r1", keys.VIEW), "view")
    time.sleep(0.5)
    return session, bus


def test_goals_over_zenoh_give_frames_and_a_view_done(small_room, tiny_catalog, tmp_path):
    spec, path = small_room
    # perfect odometry: the moves below are checked to the millimetre and millisecond
    services = {"capture": {"frames_per_view": 2, "checkpoint_dir": str(tmp_path), "frames_while_moving_m": 0.0,
                            "frames_while_turning_deg": 0.0,
                            "sim": {"scene": str(path), "catalog": str(tiny_catalog.root), "renderer": "raycast",
                                    "odometry": {"model": "perfect"}}}}
    deployment = DeploymentConfig(robot="r1", scan="s1", services=services)
    with Stack(deployment, [ServiceSpec("capture")], restart=False) as stack:
        session, bus = _watch_capture(stack)
        goals = Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "s1")
        goals.put(NavGoal(iteration=0, reason="initial"))
        frames, statuses, views = _collect(bus, 0)
        start = spec.robot_start
        assert len(frames) == 2 and views[0].first_seq == frames[0].header.seq
        assert views[0].last_seq == frames[1].header.seq
        assert views[0].odometry.distance_m == 0 and abs(views[0].pose.x - start.x) < 1e-9
        assert frames[0].depth.shape == (480, 640) and (frames[0].depth > 0).mean() > 0.5
        assert frames[0].instance_mask is None and not frames[0].labels, "a camera's frames carry no ground truth"
        # a short straight move then a turn: 0.5 m at 0.5 m/s plus turning, at the right place
        heading = start.yaw
        target = np.array([start.x + 0.3 * np.cos(heading), start.y + 0.3 * np.sin(heading)])
        goals.put(NavGoal(iteration=1, target=RobotPose(float(target[0]), float(target[1]), heading + np.pi / 2),
                          path=target[None], camera_pitch=0.2, reason="test"))
        frames, statuses, views = _collect(bus, 1)
        taken = frames
        view = [v for v in views if v.iteration == 1][0]
        final = [s for s in statuses if s.iteration == 1][-1]
        assert final.state == "reached", final.detail
        assert view.odometry.distance_m == pytest.approx(0.3, abs=1e-6)
        assert view.odometry.motion_s == pytest.approx(0.6 + 1.0, abs=1e-3)
        assert (view.pose.x, view.pose.y) == pytest.approx(tuple(target), abs=1e-6)
        while bus.inbox.get(timeout=1.0) is not None:  # each topic has its own pump: drain stragglers
            pass
        # the last goal again (its answer or its view was lost): the view's frames are sent again, no motion
        goals.put(NavGoal(iteration=1, target=RobotPose(0.0, 0.0, 0.0), path=np.array([[0.0, 0.0]])))
        frames, statuses, views = _collect(bus, 1)
        again = [v for v in views if v.iteration == 1][0]
        assert len(frames) == 2 and [s.state for s in statuses] == ["reached"]
        for sent, resent in zip(taken, frames, strict=True):  # the same frames, not new ones: the scan is unchanged
            np.testing.assert_array_equal(resent.depth, sent.depth)
            assert resent.header.seq > sent.header.seq
        assert (again.first_seq, again.last_seq) == (frames[0].header.seq, frames[1].header.seq)
        assert again.odometry.distance_m == pytest.approx(0.3, abs=1e-6)
        assert (again.pose.x, again.pose.y) == pytest.approx(tuple(target), abs=1e-6)
        while bus.inbox.get(timeout=1.0) is not None:
            pass
        goals.put(NavGoal(iteration=0))  # an older goal: ignored
        assert bus.inbox.get(timeout=1.5) is None
        bus.close()


def test_a_turn_in_place_is_taken_in_steps_with_a_frame_after_each(small_room, tiny_catalog, tmp_path):
    """A view that ends with a 150° turn: frames at 37.5°, 75° and 112.5° on the way round (steps
    of at most 45°, so each frame overlaps the one before), then the view's own."""
    spec, path = small_room
    services = {"capture": {"checkpoint_dir": str(tmp_path), "frames_while_moving_m": 0.0,
                            "sim": {"scene": str(path), "catalog": str(tiny_catalog.root), "renderer": "raycast",
                                    "odometry": {"model": "perfect"}}}}
    with Stack(DeploymentConfig(robot="r1", scan="s1", services=services), [ServiceSpec("capture")],
               restart=False) as stack:
        session, bus = _watch_capture(stack)
        goals = Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "s1")
        goals.put(NavGoal(iteration=0, reason="initial"))
        _collect(bus, 0)
        start = spec.robot_start
        target = np.array([start.x + 0.3 * np.cos(start.yaw), start.y + 0.3 * np.sin(start.yaw)])
        goals.put(NavGoal(iteration=1, target=RobotPose(float(target[0]), float(target[1]), start.yaw + np.radians(150)),
                          path=target[None], reason="test"))
        frames, statuses, views = _collect(bus, 1)
        view = [v for v in views if v.iteration == 1][0]
        taken = sorted((f for f in frames if view.first_seq <= f.header.seq <= view.last_seq), key=lambda f: f.header.seq)
        headings = [np.degrees(np.arctan2(f.T_world_cam[1, 2], f.T_world_cam[0, 2]) - start.yaw) for f in taken]
        np.testing.assert_allclose((np.array(headings) + 180) % 360 - 180, [37.5, 75.0, 112.5, 150.0], atol=1e-6)
        assert [s.state for s in statuses if s.iteration == 1][-1] == "reached"
        assert all(np.hypot(f.T_world_cam[0, 3] - target[0], f.T_world_cam[1, 3] - target[1]) < 0.2 for f in taken)
        bus.close()
        session.close()


def test_an_unreadable_checkpoint_is_set_aside_and_capture_starts_clean(small_room, tiny_catalog, tmp_path):
    spec, path = small_room
    checkpoint = tmp_path / "r1" / "s1" / "capture.json"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_text('{"iteration": 7, "pose": {"x": 1.5, "y"')  # cut short by a crash
    services = {"capture": {"checkpoint_dir": str(tmp_path),
                            "sim": {"scene": str(path), "catalog": str(tiny_catalog.root), "renderer": "raycast"}}}
    with Stack(DeploymentConfig(robot="r1", scan="s1", services=services), [ServiceSpec("capture")],
               restart=False, log_dir=tmp_path / "logs") as stack:
        session, bus = _watch_capture(stack)
        Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "s1").put(NavGoal(iteration=0))
        _, _, views = _collect(bus, 0)  # goal 0 is not "already executed": iteration 7 was not restored
        assert (views[0].pose.x, views[0].pose.y) == pytest.approx((spec.robot_start.x, spec.robot_start.y))
        bus.close()
        session.close()
        assert stack.processes["capture"].poll() is None
    assert (tmp_path / "r1" / "s1" / "capture.json.bad").read_text().startswith('{"iteration": 7')
    assert '"iteration": 0' in checkpoint.read_text()  # the clean start's own checkpoint
    assert "unreadable checkpoint set aside; starting clean" in (tmp_path / "logs" / "capture.log").read_text()


def test_an_unreadable_checkpoint_is_restored_from_its_mirror_copy(small_room, tiny_catalog, tmp_path):
    spec, path = small_room
    checkpoint = tmp_path / "r1" / "s1" / "capture.json"
    checkpoint.parent.mkdir(parents=True)
    pose = {"x": spec.robot_start.x + 0.2, "y": spec.robot_start.y, "yaw": spec.robot_start.yaw}
    checkpoint.with_name("capture.json.mirror").write_text(json.dumps({
        "iteration": 3, "pose": pose, "odometry": {"distance_m": 2.5, "motion_s": 9.0}, "camera_pitch": 0.3}))
    checkpoint.write_text('{"iteration": 4, "pose": {"x": 1.5, "y"')  # the file itself, cut short
    services = {"capture": {"checkpoint_dir": str(tmp_path),
                            "sim": {"scene": str(path), "catalog": str(tiny_catalog.root), "renderer": "raycast"}}}
    with Stack(DeploymentConfig(robot="r1", scan="s1", services=services), [ServiceSpec("capture")],
               restart=False, log_dir=tmp_path / "logs") as stack:
        session, bus = _watch_capture(stack)
        Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "s1").put(NavGoal(iteration=4))
        _, _, views = _collect(bus, 4)  # goal 4 is new to the restored iteration 3: taken where view 3 was
        assert (views[0].pose.x, views[0].pose.y) == pytest.approx((pose["x"], pose["y"]), abs=1e-6)
        assert views[0].odometry.distance_m == pytest.approx(2.5)
        bus.close()
        session.close()
    assert (tmp_path / "r1" / "s1" / "capture.json.bad").read_text().startswith('{"iteration": 4')
    log = (tmp_path / "logs" / "capture.log").read_text()
    assert "unreadable checkpoint set aside; resuming from its mirror copy" in log


def test_only_the_oracle_preset_publishes_the_simulators_masks(small_room, tiny_catalog):
    _, path = small_room
    for masks in (False, True):
        backend = SimBackend(SimBackendConfig(scene=str(path), catalog=str(tiny_catalog.root), renderer="raycast",
                                              masks=masks))
        try:
            frame = backend.capture()
        finally:
            backend.close()
        assert (frame.instance_mask is not None) == masks and (masks or not frame.labels)


def test_a_restarted_sim_resumes_where_the_robot_stopped_not_at_its_last_view(small_room, tiny_catalog, tmp_path):
    """Killed on the way to a goal (a frame logged there), the simulated robot is where it stopped:
    its true and odometry poses come from the truth log, not from the last view's checkpoint."""
    _, path = small_room
    config = SimBackendConfig(scene=str(path), catalog=str(tiny_catalog.root), renderer="raycast",
                              truth_log=str(tmp_path / "truth.jsonl"))
    first = SimBackend(config)
    try:
        view_pose = first.pose
        first.capture()  # the last view, checkpointed at view_pose
        for step in ((0.3, 0.0), (-0.3, 0.0), (0.0, 0.3), (0.0, -0.3)):  # a way the room leaves open
            first.move(np.array([[view_pose.x + step[0], view_pose.y + step[1]]]), None, None)
            if np.hypot(first.pose.x - view_pose.x, first.pose.y - view_pose.y) > 0.1:
                break
        first.capture()  # a frame on the way; then the process dies
        stopped, true_stopped = first.pose, first.simulator.robot_pose
        drift_state = first.drift.rng.bit_generator.state
    finally:
        first.close()
    assert np.hypot(stopped.x - view_pose.x, stopped.y - view_pose.y) > 0.1
    second = SimBackend(config)
    try:
        second.restore(view_pose, 0.0, views=1)
        assert (second.pose.x, second.pose.y, second.pose.yaw) == pytest.approx((stopped.x, stopped.y, stopped.yaw))
        true = second.simulator.robot_pose
        assert (true.x, true.y) == pytest.approx((true_stopped.x, true_stopped.y))
        assert second.drift.rng.bit_generator.state == drift_state  # the drift goes on, not from its start
    finally:
        second.close()


def test_a_robot_on_its_path_goes_on_from_where_it_stands():
    from services.capture.service import remaining_path

    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    rest, travelled = remaining_path(path, np.array([0.0, 0.0]))  # at the start: all of it
    np.testing.assert_allclose(rest, path)
    assert travelled == 0.0
    rest, travelled = remaining_path(path, np.array([1.2, 0.1]))
    np.testing.assert_allclose(rest, [[1.2, 0.0], [2.0, 0.0], [2.0, 2.0]])
    assert travelled == pytest.approx(1.2)
    resumed = resample_path(rest, np.array([1.2, 0.1]), 1.0, travelled)  # its next stop is the whole path's at 2 m
    assert [c[-1].tolist() for c in resumed] == [[2.0, 0.0], [2.0, 1.0], [2.0, 2.0]]
    rest, travelled = remaining_path(path, np.array([2.1, 1.0]))
    np.testing.assert_allclose(rest, [[2.0, 1.0], [2.0, 2.0]])
    assert travelled == pytest.approx(3.0)
    assert remaining_path(path, np.array([1.0, 1.0]))[1] == 0.0  # off the path: unchanged
    np.testing.assert_allclose(remaining_path(path[:1], np.array([0.5, 0.0]))[0], path[:1])
    # resumed 1.2 m along, its chunks end where the whole path's do (every metre from its start)
    whole = resample_path(path, np.zeros(2), 1.0)
    resumed = resample_path(rest, np.array([2.1, 1.0]), 1.0, travelled)
    assert [c[-1].tolist() for c in resumed] == [c[-1].tolist() for c in whole[-len(resumed):]]
