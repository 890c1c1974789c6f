"""Counterfactual NBV ablations: when two chosen views count as the same (the replay itself is
checked end to end on a real scan's recording in tests/services/app/test_scan.py)."""

from __future__ import annotations

import math

from common.messages import RobotPose
from services.planner.counterfactual import CounterfactualConfig, same_view


def test_views_are_the_same_within_the_position_and_heading_bounds():
    config = CounterfactualConfig(position_m=0.25, heading_deg=15.0)
    here = RobotPose(x=1.0, y=2.0, yaw=math.radians(179.0))
    assert same_view(here, RobotPose(x=1.2, y=2.1, yaw=math.radians(-170.0)), config)  # 0.22 m, 11° across ±180°
    assert not same_view(here, RobotPose(x=1.3, y=2.0, yaw=here.yaw), config)  # 0.3 m away
    assert not same_view(here, RobotPose(x=1.0, y=2.0, yaw=math.radians(160.0)), config)  # turned 19°
    assert same_view(None, None, config)  # both end the scan
    assert not same_view(here, None, config) and not same_view(None, here, config)
