"""The frontier (explore_lite-style) and coverage (AsyncScan-style) baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest
from planner_rooms import room_grid

from common.messages import OBSTACLE, UNKNOWN, OccupancyGrid, RobotPose
from services.planner.baselines import coverage_nbv, frontier_nbv, visible_unknown_area
from services.planner.decision import InterestPoints, NBVConfig, PlanningInput
from services.planner.frontiers import FrontierConfig, extract_frontiers
from services.planner.navigation import NavigationConfig, Navigator
from services.planner.viewpoints import ViewCameraConfig


def _inputs(grid, robot=RobotPose(0.6, 2.0, 0.0), looked_at=np.zeros((0, 2))):
    navigator = Navigator(grid, robot, NavigationConfig())
    frontiers = extract_frontiers(grid.cells, navigator.frame, FrontierConfig())
    return PlanningInput(navigator=navigator, floor_z=0.0, frontiers=frontiers, interest=InterestPoints(),
                         looked_at=looked_at)


def test_frontier_baseline_weighs_travel_against_size():
    # a 0.6 m opening in the west wall and the 4 m frontier of the unknown east half
    def known(xy):
        return (xy[:, 0] < 4.0) & ~((xy[:, 0] < 0.05) & (np.abs(xy[:, 1] - 2.0) < 0.3))

    grid = room_grid(8.0, 4.0, known=known)
    robot = RobotPose(1.6, 2.0, 0.0)
    decision = frontier_nbv(_inputs(grid, robot), NBVConfig())
    # west: 3 * ~1.3 m - ~0.6 m; east: 3 * ~2.1 m - ~4 m: the long frontier wins by its size
    assert decision.goal is not None and decision.goal.reason == "frontier"
    assert decision.goal.target.x > 3.0
    assert decision.goal.target.yaw == pytest.approx(0.0, abs=0.2)
    no_gain = NBVConfig()
    no_gain.frontier_baseline.gain_scale = 0.0
    nearest = frontier_nbv(_inputs(grid, robot), no_gain)
    assert nearest.goal.target.x < 1.0  # by travel alone the opening behind is nearer
    navigator = _inputs(grid, robot).navigator
    for goal in (decision.goal, nearest.goal):
        cell = navigator.frame.to_cell(np.array([goal.target.x, goal.target.y]))
        assert navigator.traversable[cell[0], cell[1]]
        assert navigator.unknown_distance_m[cell[0], cell[1]] >= 0.25


def test_frontier_baseline_ends_without_frontiers_and_blacklists_looked_at_ones():
    assert frontier_nbv(_inputs(room_grid(4.0, 4.0)), NBVConfig()).done_reason == "no frontier left"
    grid = room_grid(8.0, 4.0, known=lambda xy: xy[:, 0] < 4.0)
    first = frontier_nbv(_inputs(grid), NBVConfig())
    again = frontier_nbv(_inputs(grid, looked_at=first.goal.focus_xy[None]), NBVConfig())
    assert again.goal is None or np.linalg.norm(again.goal.focus_xy - first.goal.focus_xy) > 0.5


def _open_grid(unknown_beyond_x=None, wall_x=None):
    resolution = 0.05
    shape = (200, 200)  # 10 m x 10 m, origin at (-5, -5)
    cells = np.ones(shape, dtype=np.uint8)
    obstacles = np.zeros(shape, dtype=np.uint8)
    x = -5 + (np.arange(200) + 0.5) * resolution
    if unknown_beyond_x is not None:
        cells[:, x > unknown_beyond_x] = UNKNOWN
    if wall_x is not None:
        cells[:, np.abs(x - wall_x) < 0.025] = OBSTACLE
        obstacles[:, np.abs(x - wall_x) < 0.025] = 1
    return OccupancyGrid(cells=cells, obstacles=obstacles, origin=np.array([-5.0, -5.0]), resolution=resolution)


def test_visible_unknown_area_is_the_view_wedge():
    camera = ViewCameraConfig()
    navigator = Navigator(_open_grid(unknown_beyond_x=-10), RobotPose(0.0, 0.0, 0.0), NavigationConfig())
    all_unknown = np.full((200, 200), UNKNOWN, dtype=np.uint8)
    area = visible_unknown_area(all_unknown, navigator, np.zeros((1, 2)), np.array([0.0, math.pi / 2]), camera,
                                math.radians(1.0))
    wedge = camera.half_hfov * camera.range_m ** 2  # sector of angle 2 * half_hfov
    assert area[0] == pytest.approx([wedge, wedge], rel=0.04)
    # a wall 2 m ahead stops the rays: the visible part is the triangle d² tan(half_hfov)
    walled = _open_grid(wall_x=2.0)
    walled.cells[:] = UNKNOWN
    walled.cells[walled.obstacles == 1] = OBSTACLE
    blocked = visible_unknown_area(walled.cells, navigator, np.zeros((1, 2)), np.array([0.0]), camera,
                                   math.radians(1.0))
    assert blocked[0, 0] == pytest.approx(1.975 ** 2 * math.tan(camera.half_hfov), rel=0.05)


def test_coverage_goes_where_unknown_floor_is_and_stops_when_none_is_left():
    grid = room_grid(8.0, 4.0, known=lambda xy: xy[:, 0] < 4.0)
    decision = coverage_nbv(_inputs(grid), NBVConfig())
    assert decision.goal is not None and decision.goal.reason == "coverage"
    assert abs(math.cos(decision.goal.target.yaw) - 1.0) < 0.3  # faces east, toward the unknown half
    assert decision.candidates and all(c.heat == 0.0 for c in decision.candidates)
    done = coverage_nbv(_inputs(room_grid(8.0, 4.0)), NBVConfig())
    assert done.goal is None and done.done_reason == "no unknown area left in view"


def test_random_views_are_reachable_seeded_and_end_with_the_frontiers():
    from services.planner.baselines import random_nbv

    grid = room_grid(8.0, 4.0, known=lambda xy: xy[:, 0] < 4.0)
    first = random_nbv(_inputs(grid), NBVConfig())
    assert first.goal is not None and first.goal.reason == "random" and first.goal.path.reachable
    navigator = _inputs(grid).navigator
    cell = navigator.frame.to_cell(np.array([first.goal.target.x, first.goal.target.y]))
    assert navigator.traversable[cell[0], cell[1]]
    again = random_nbv(_inputs(grid), NBVConfig())  # the same step draws the same view...
    assert (again.goal.target.x, again.goal.target.y, again.goal.target.yaw) == \
        (first.goal.target.x, first.goal.target.y, first.goal.target.yaw)
    later = [random_nbv(_inputs(grid, looked_at=np.zeros((k, 2))), NBVConfig()).goal for k in range(1, 6)]
    targets = {(round(g.target.x, 3), round(g.target.y, 3), round(g.target.yaw, 3)) for g in later}
    assert len(targets) == 5  # ...later steps draw others
    reseeded = NBVConfig()
    reseeded.random_baseline.seed = 1
    other = random_nbv(_inputs(grid), reseeded).goal
    assert (other.target.x, other.target.y, other.target.yaw) != (first.goal.target.x, first.goal.target.y,
                                                                  first.goal.target.yaw)
    done = random_nbv(_inputs(room_grid(4.0, 4.0)), NBVConfig())
    assert done.goal is None and done.done_reason == "no frontier left"
