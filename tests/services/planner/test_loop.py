"""The scan loop driven in-process: goals, budget, failures of experts and of the base, a whole scan."""

from __future__ import annotations

import math

import numpy as np
import pytest
from planner_experts import fake_perception, fake_retrieval
from planner_rooms import box_scan, room_grid, room_layout, scene_state

from common.messages import NavStatus, ObjectState, RobotPose
from common.obb import OBB
from services.planner.decision import LookAroundConfig, NBVConfig
from services.planner.loop import ScanLoop, ScanLoopConfig, describe

TABLE = OBB.from_yaw([2.0, 1.5, 0.375], 0.0, [1.2, 0.8, 0.75])
FOOTPRINT = (1.4, 1.1, 2.6, 1.9)


def _objects(version=1):
    return [ObjectState(id=1, category_scores={"cabinet": 1.0}, version=version, n_frames=1,
                        points=box_scan(TABLE, side="view").astype(np.float32))]


def _loop(catalog, perception=None, **config):
    samples = lambda cad_id: catalog.surface_points(cad_id, 4096)  # noqa: E731
    return ScanLoop(ScanLoopConfig(**config), perception or fake_perception(), fake_retrieval(catalog), samples)


def _half_known_state(iteration, robot=RobotPose(0.6, 0.6, 0.0)):
    grid = room_grid(6.0, 4.0, known=lambda xy: xy[:, 0] < 3.0, footprints=(FOOTPRINT,))
    return scene_state(iteration, grid, room_layout(6.0, 4.0), _objects(), robot)


def test_a_camera_that_cannot_tilt_widens_the_blind_ring(tiny_catalog):
    assert _loop(tiny_catalog).navigation.blind_radius_m == 0.5  # the 50 deg look-around sees from 0.44 m
    fixed = _loop(tiny_catalog, nbv=NBVConfig(look_around=LookAroundConfig(pitch_deg=15.0)))
    assert fixed.navigation.blind_radius_m == pytest.approx(1.77, abs=0.01)


def test_goal_zero_captures_in_place(tiny_catalog):
    goal = _loop(tiny_catalog).initial_goal()
    assert goal.iteration == 0 and goal.path.shape == (0, 2) and goal.reason == "initial"
    assert goal.camera_pitch == pytest.approx(math.radians(15))


def test_a_state_gives_recomposition_interest_and_the_next_goal(tiny_catalog):
    loop = _loop(tiny_catalog)
    step = loop.on_state(_half_known_state(0))
    assert step.recomposition.iteration == 0 and [o.id for o in step.recomposition.objects] == [1]
    assert step.interest.iteration == 0 and len(step.interest.frontier_points) > 0
    assert len(step.interest.object_points) == 1  # one view of the cabinet: its back is unseen
    assert step.goal.iteration == 1 and step.done is None and len(step.goal.path) >= 2
    assert step.interest.candidates[step.interest.chosen].target == step.goal.target
    assert step.own_s > 0 and step.expert_s >= 0 and step.nbv_s <= step.own_s
    assert describe(step)["goal"] == 1
    assert loop.on_state(_half_known_state(0)) is None  # a repeated state is ignored


def test_the_loop_survives_experts_that_time_out(tiny_catalog):
    perception = fake_perception()
    perception.failing = {"pose", "relate"}
    loop = _loop(tiny_catalog, perception=perception)
    step = loop.on_state(_half_known_state(0))
    assert step.recomposition.objects == [] and len(step.failures) == 1  # pose failed; nothing to relate
    assert step.goal is not None  # exploration goes on
    perception.failing = set()
    later = loop.on_state(_half_known_state(1, robot=step.goal.target))
    assert [o.id for o in later.recomposition.objects] == [1] and not later.failures


def test_the_view_budget_ends_the_scan(tiny_catalog):
    loop = _loop(tiny_catalog, max_views=2)
    assert loop.on_state(_half_known_state(0)).goal.iteration == 1
    step = loop.on_state(_half_known_state(1))
    assert step.goal is None and step.done.reason == "view budget spent" and step.done.iterations == 2
    assert loop.on_state(_half_known_state(2)) is None


def test_a_recording_is_scanned_in_place_until_its_last_view(tiny_catalog):
    loop = _loop(tiny_catalog, method="recording")
    here = RobotPose(0.6, 0.6, 0.3)
    step = loop.on_state(_half_known_state(0, robot=here))
    assert step.goal.iteration == 1 and step.goal.path.shape == (0, 2) and step.goal.reason == "recording"
    assert step.goal.target == here and [o.id for o in step.recomposition.objects] == [1]
    loop.on_status(NavStatus(iteration=1, state="moving", last_view=True))  # only a final status counts
    assert loop.on_state(_half_known_state(1, robot=here)).goal.iteration == 2
    loop.on_status(NavStatus(iteration=2, state="reached", last_view=True))
    last = loop.on_state(_half_known_state(2, robot=here))
    assert last.goal is None and last.done.reason == "the recording ended" and last.done.iterations == 3


def test_a_failed_move_is_not_repeated(tiny_catalog):
    loop = _loop(tiny_catalog)
    first = loop.on_state(_half_known_state(0)).goal
    start = first.path[0]
    stop = start + 0.5 * (first.path[1] - start) / np.linalg.norm(first.path[1] - start)
    loop.on_status(NavStatus(iteration=1, state="failed", pose=RobotPose(*stop, 0.0), detail="blocked"))
    second = loop.on_state(_half_known_state(1)).goal
    assert math.hypot(second.target.x - first.target.x, second.target.y - first.target.y) > 0.3
    # what blocked the base is remembered just ahead of where it stopped, along its path
    blocked, = loop.blocked_points
    ahead = loop.config.navigation.robot_radius_m + loop.config.navigation.blocked_radius_m / 2
    np.testing.assert_allclose(np.linalg.norm(blocked - stop), ahead, atol=1e-9)


def test_a_whole_scan_of_a_room_ends_with_the_room_known(tiny_catalog):
    """Views reveal their wedge of the room (no occlusion) until the NBV finds nothing left."""
    room = (6.0, 4.0)
    footprints = (FOOTPRINT, (4.2, 2.8, 5.2, 3.6))
    probe = room_grid(*room, footprints=footprints)
    rows, cols = np.indices(probe.cells.shape)
    centres = probe.origin + (np.stack([cols, rows], -1).reshape(-1, 2) + 0.5) * probe.resolution
    seen = np.zeros(len(centres), dtype=bool)
    loop = _loop(tiny_catalog)
    pose = RobotPose(0.6, 0.6, 0.3)
    for iteration in range(30):
        offset = centres - [pose.x, pose.y]
        bearing = (np.arctan2(offset[:, 1], offset[:, 0]) - pose.yaw + np.pi) % (2 * np.pi) - np.pi
        seen |= (np.hypot(*offset.T) <= 4.0) & (np.abs(bearing) <= loop.config.nbv.camera.half_hfov)
        grid = room_grid(*room, known=lambda xy, mask=seen.copy(): mask, footprints=footprints)
        step = loop.on_state(scene_state(iteration, grid, room_layout(*room), _objects(), pose))
        if step.done is not None:
            break
        pose = step.goal.target
    assert step.done is not None and step.done.reason != "view budget spent"
    inside = (centres[:, 0] > 0.3) & (centres[:, 0] < room[0] - 0.3) & (centres[:, 1] > 0.3) & (centres[:, 1] < room[1] - 0.3)
    assert seen[inside].mean() > 0.95
    assert 3 <= step.done.iterations <= 30
