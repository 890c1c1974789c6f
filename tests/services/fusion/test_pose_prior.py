"""The odometry prior's planar Kalman filter, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import camera_pose
from services.fusion.pose_prior import apply_delta, fuse, mahalanobis_sq, planar_delta, propagate


def test_planar_delta_and_apply_delta_invert_each_other():
    start = camera_pose(np.array([1.0, 2.0, 1.3]), math.radians(30), 0.3)
    delta = np.array([math.radians(5), 0.1, -0.2])
    moved = apply_delta(start, delta)
    np.testing.assert_allclose(moved[:3, 3], [1.1, 1.8, 1.3])  # turned about its own position
    np.testing.assert_allclose(planar_delta(start, moved), delta, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        planar_delta(np.eye(3), moved)


def test_a_heading_error_swings_the_position_by_its_lever():
    covariance = np.diag([0.1 ** 2, 0.0, 0.0])  # 0.1 rad of heading error, the position exact
    grown = propagate(covariance, np.array([2.0, 0.0]), np.array([0.0, 0.01, 0.01]))
    # driving 2 m along x with it: 0.2 m of error across the path, correlated with the heading
    np.testing.assert_allclose(grown, [[0.01, 0.0, 0.02], [0.0, 1e-4, 0.0], [0.02, 0.0, 0.04 + 1e-4]])


def test_fuse_weighs_prediction_and_registration_by_their_information():
    delta = np.array([0.02, 0.1, -0.05])
    exact, _ = fuse(np.zeros((3, 3)), np.eye(3) * 1e4, delta)
    np.testing.assert_allclose(exact, 0.0)  # an exact prediction stays put
    blind, kept = fuse(np.eye(3) * 0.01, np.zeros((3, 3)), delta)
    np.testing.assert_allclose(blind, 0.0)  # a registration that constrains nothing moves nothing
    np.testing.assert_allclose(kept, np.eye(3) * 0.01)
    half, covariance = fuse(np.eye(3) * 0.01, np.eye(3) * 100.0, delta)  # equal variances: halfway
    np.testing.assert_allclose(half, delta / 2)
    np.testing.assert_allclose(covariance, np.eye(3) * 0.005)


def test_mahalanobis_counts_only_constrained_directions():
    information = np.diag([0.0, 100.0, 100.0])  # heading unconstrained, x and y at 0.1 m
    delta = np.array([1.0, 0.3, 0.0])
    # x: 0.3 m against a variance 0.01 (prediction) + 0.01 (registration) -> 0.09 / 0.02
    assert mahalanobis_sq(np.eye(3) * 0.01, information, delta, floor=1.0) == pytest.approx(4.5)
    assert mahalanobis_sq(np.eye(3) * 0.01, np.zeros((3, 3)), delta, floor=1.0) == 0.0
