"""What the scan monitor makes of the loop's messages: views, goals, compute on the critical path."""

from __future__ import annotations

import pytest

from common.messages import NavGoal, Odometry, Recomposition, RobotPose, ScanDone, ViewDone
from services.app.monitor import ScanProgress


def _stamped(msg, stamp):
    msg.header.stamp = stamp
    return msg


def test_a_resent_goal_and_a_recaptured_view_count_once():
    progress = ScanProgress()
    view = lambda k, stamp, metres: _stamped(ViewDone(iteration=k, pose=RobotPose(metres, 0.0, 0.0),  # noqa: E731
                                                      odometry=Odometry(distance_m=metres)), stamp)
    for msg in (_stamped(NavGoal(iteration=0), 0.0), _stamped(NavGoal(iteration=0), 5.0),  # goal 0 resent
                view(0, 6.0, 0.0), _stamped(NavGoal(iteration=1), 6.5), view(1, 9.0, 1.0), view(1, 14.0, 1.0),
                _stamped(NavGoal(iteration=1), 14.0), Recomposition(iteration=1), _stamped(ScanDone(iterations=2), 14.25)):
        progress.record(msg)
    assert [g.iteration for g in progress.goals] == [0, 1] and [v.iteration for v in progress.views] == [0, 1]
    assert progress.meters == 1.0 and progress.done is not None and progress.latest_recomposition == 1
    # view 0 -> goal 1 (first sent at 6.5) and the last view (recaptured at 14.0) -> ScanDone
    assert progress.compute_s == pytest.approx(0.5 + 0.25)
    assert progress.compute_s_until(0) == pytest.approx(0.5) and progress.compute_s_until(1) == pytest.approx(0.75)


def test_recovery_counters_add_up_across_a_service_restart():
    from common.messages import Health

    progress, banked, uptimes = ScanProgress(), {}, {}
    health = lambda uptime, **counters: Health(service="planner", instance="robot0-0", uptime_s=uptime,  # noqa: E731
                                               counters={"received": 40, **counters})
    progress.record_health(health(4.0, goals_resent=1), banked, uptimes)
    progress.record_health(health(6.0, goals_resent=2), banked, uptimes)
    progress.record_health(health(1.0, views_retaken=1), banked, uptimes)  # restarted: its counters start again
    progress.record_health(health(3.0, views_retaken=1, goals_resent=1), banked, uptimes)
    assert progress.recovered == {"planner/robot0-0": {"goals_resent": 3, "views_retaken": 1}}
