"""Camera pose angles: camera_heading inverts camera_pose on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import camera_heading, camera_pose


@pytest.mark.parametrize(("yaw", "pitch"), [(0.0, 0.0), (math.pi / 2, 0.3), (-2.5, -0.2), (3.0, 1.2)])
def test_camera_heading_inverts_camera_pose(yaw, pitch):
    assert camera_heading(camera_pose(np.array([1.0, 2.0, 1.3]), yaw, pitch)) == pytest.approx((yaw, pitch))


def test_camera_heading_of_hand_computed_axes():
    # optical axis along world +y: image right is world +x, image down world -z
    looking_y = np.eye(4)
    looking_y[:3, :3] = np.stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]], axis=1)  # columns: right, down, forward
    assert camera_heading(looking_y) == pytest.approx((math.pi / 2, 0.0))
    straight_down = camera_pose(np.zeros(3), 0.7, math.pi / 2)
    assert camera_heading(straight_down) == pytest.approx((0.7, math.pi / 2))
