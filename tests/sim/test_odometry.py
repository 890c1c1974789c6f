"""The drifting odometry: hand-computed legs, the perfect model, and the error statistics over many runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import RobotPose
from sim.odometry import DriftingOdometry, Leg, OdometryModelConfig, advance, commanded_legs


def test_commanded_legs_turn_then_drive_and_end_on_the_final_yaw():
    legs = commanded_legs(RobotPose(0.0, 0.0, 0.0), np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 2.0]]), math.pi)
    assert [round(leg.turn, 6) for leg in legs] == [round(math.pi / 4, 6), round(math.pi / 4, 6), round(math.pi / 2, 6)]
    assert [round(leg.distance, 6) for leg in legs] == [round(math.sqrt(2), 6), 1.0, 0.0]


def test_advance_along_a_drifting_arc():
    pose = advance(RobotPose(1.0, 0.0, 0.0), math.pi / 2, 2.0, drift=0.2)
    assert (pose.x, pose.y) == pytest.approx((1.0 + 2.0 * math.cos(math.pi / 2 + 0.1), 2.0 * math.sin(math.pi / 2 + 0.1)))
    assert pose.yaw == pytest.approx(math.pi / 2 + 0.2)


def test_perfect_odometry_is_the_true_motion():
    model = DriftingOdometry(OdometryModelConfig(model="perfect"), seed=3)
    assert model.true_leg(Leg(turn=0.7, distance=2.5)) == (0.7, 2.5, 0.0)


def test_the_errors_have_the_configured_statistics():
    config = OdometryModelConfig(translation_noise=0.0, rotation_noise=0.0)
    runs = [DriftingOdometry(config, seed) for seed in range(2000)]
    scale = np.array([run.scale for run in runs]) - 1
    turn = np.array([run.turn_scale for run in runs]) - 1
    drift = np.degrees([run.drift_rad_per_m for run in runs])
    for values, std in ((scale, 0.02), (turn, 0.02), (drift, 1.0)):
        assert abs(values.mean()) < 4 * std / math.sqrt(len(values))
        assert values.std() == pytest.approx(std, rel=0.08)
    # a commanded leg in one run: the true turn and distance undo that run's scale errors
    run = runs[0]
    turn_true, distance_true, drift_true = run.true_leg(Leg(turn=1.0, distance=3.0))
    assert turn_true == pytest.approx(1.0 / run.turn_scale) and distance_true == pytest.approx(3.0 / run.scale)
    assert drift_true == pytest.approx(run.drift_rad_per_m * distance_true)
    noisy = DriftingOdometry(OdometryModelConfig(scale_error=0.0, turn_error=0.0, yaw_drift_deg_per_m=0.0), seed=1)
    distances = np.array([noisy.true_leg(Leg(turn=0.0, distance=1.0))[1] for _ in range(4000)])
    assert distances.std() == pytest.approx(0.01, rel=0.08) and abs(distances.mean() - 1.0) < 1e-3


def test_a_model_name_is_checked():
    with pytest.raises(ValueError, match="drift, perfect"):
        OdometryModelConfig(model="wheels")
