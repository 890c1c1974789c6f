"""Viewpoints C1/C2 around a candidate point (paper §5.2, Fig. 8 b) and the camera's view."""

from __future__ import annotations

import math

import numpy as np
import pytest
from planner_rooms import room_grid

from common.messages import RobotPose
from services.planner.navigation import NavigationConfig, Navigator
from services.planner.viewpoints import (
    ViewCameraConfig,
    ViewpointConfig,
    best_view,
    camera_of,
    circle_offsets,
    count_in_view,
    in_frustum,
    in_horizontal_view,
)

CAMERA = ViewCameraConfig()


def test_the_d435i_half_field_of_view():
    assert math.degrees(CAMERA.half_hfov) == pytest.approx(27.49, abs=0.01)


def test_the_nearest_floor_the_camera_sees():
    # 1.3 m up; the lower image edge is atan(240 / 615) = 21.31 deg below the optical axis
    assert CAMERA.nearest_floor_m(15.0) == pytest.approx(1.3 / math.tan(math.radians(36.31)), abs=2e-3)  # 1.77 m
    assert CAMERA.nearest_floor_m(50.0) == pytest.approx(1.3 / math.tan(math.radians(71.31)), abs=2e-3)  # 0.44 m
    assert CAMERA.nearest_floor_m(70.0) == 0.0  # the lower edge looks straight down or behind


def test_frustum_of_a_pitched_camera():
    pose = camera_of(np.zeros(2), 0.0, 0.0, CAMERA)
    assert np.allclose(pose[:3, 3], [0, 0, 1.3])
    along_axis = np.array([0.0, 0.0, 1.3]) + 2.0 * np.array([math.cos(CAMERA.pitch), 0.0, -math.sin(CAMERA.pitch)])
    points = np.array([along_axis, [-2.0, 0.0, 1.3], [2.0, 0.0, 3.3], [5.0, 0.0, 0.2], [1.0, 0.0, 0.0]])
    # ahead on the axis: in; behind: out; far above: out; beyond range: out; the floor 1 m ahead is
    # 52° below the camera, beyond the 15° + 21.3° the image reaches: out
    assert in_frustum(pose, points, CAMERA).tolist() == [True, False, False, False, False]


def test_horizontal_view_is_the_wedge_in_range():
    bearing_in, bearing_out = math.radians(27.0), math.radians(28.0)
    points = np.array([[2 * math.cos(bearing_in), 2 * math.sin(bearing_in)], [2 * math.cos(bearing_out), 2 * math.sin(bearing_out)],
                       [0.1, 0.0], [4.5, 0.0], [-2.0, 0.0]])
    assert in_horizontal_view(np.zeros(2), 0.0, points, CAMERA).tolist() == [True, False, False, False, False]


def test_circle_offsets_alternate_nearest_first():
    assert np.degrees(circle_offsets(math.radians(90))).tolist() == pytest.approx([0, 90, -90, 180])
    assert len(circle_offsets(math.radians(15))) == 24


def _navigator(footprints=()):
    grid = room_grid(6.0, 6.0, footprints=footprints)
    return Navigator(grid, RobotPose(0.5, 0.5, 0.0), NavigationConfig())


def test_c2_sees_all_its_interest_points_where_c1_does_not():
    navigator = _navigator()
    candidate = np.array([3.0, 3.0, 0.1])
    frontier = np.array([3.9, 3.0, 0.0])
    interest = np.array([frontier, [3.2, 3.8, 0.5], [3.6, 3.4, 0.6]])  # all within the candidate's 1 m ROI
    on_floor = np.array([True, False, False])
    c1_seen = count_in_view(np.array([2.0, 3.0]), 0.0, 0.0, interest, on_floor, CAMERA)
    assert c1_seen < 3  # C1 (west of the candidate, facing east) misses the points to the north
    view = best_view(candidate, frontier[:2], interest, on_floor, 0.0, navigator, CAMERA, ViewpointConfig())
    assert view.seen == view.assigned == 3
    assert not np.allclose(view.xy, [2.0, 3.0])
    assert np.linalg.norm(view.xy - candidate[:2]) == pytest.approx(1.0)
    towards = candidate[:2] - view.xy
    assert math.atan2(towards[1], towards[0]) == pytest.approx(view.yaw)
    assert count_in_view(view.xy, view.yaw, 0.0, interest, on_floor, CAMERA) == 3
    seen_3d = in_frustum(camera_of(view.xy, view.yaw, 0.0, CAMERA), interest[1:], CAMERA)
    assert seen_3d.all()


def test_c1_is_kept_when_it_sees_everything():
    navigator = _navigator()
    candidate = np.array([3.0, 3.0, 0.5])
    frontier = np.array([4.5, 3.0, 0.0])
    view = best_view(candidate, frontier[:2], frontier[None], np.array([True]), 0.0, navigator, CAMERA,
                     ViewpointConfig())
    assert np.allclose(view.xy, [2.0, 3.0]) and view.yaw == pytest.approx(0.0)


def test_viewpoints_never_stand_on_obstacles():
    # a sofa fills the west side of the candidate's circle, C1 would stand in it
    navigator = _navigator(footprints=((1.2, 2.0, 2.4, 4.0),))
    candidate = np.array([3.0, 3.0, 0.5])
    view = best_view(candidate, np.array([4.5, 3.0]), np.array([[4.5, 3.0, 0.0]]), np.array([True]), 0.0,
                     navigator, CAMERA, ViewpointConfig())
    assert view is not None and navigator.reachable(view.xy[None])[0]
    cell = navigator.frame.to_cell(view.xy)
    assert navigator.traversable[cell[0], cell[1]]
    assert not (1.2 - 0.25 < view.xy[0] < 2.4 + 0.25 and 2.0 - 0.25 < view.xy[1] < 4.0 + 0.25)


def test_no_view_when_the_whole_circle_is_blocked():
    navigator = _navigator(footprints=((1.5, 1.5, 4.5, 4.5),))
    assert best_view(np.array([3.0, 3.0, 0.5]), None, np.zeros((0, 3)), np.zeros(0, dtype=bool), 0.0,
                     navigator, CAMERA, ViewpointConfig()) is None
