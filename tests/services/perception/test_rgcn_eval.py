"""Refinement figures: PA by each object's own ground truth, overlap, floating and correlation error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import yaw_matrix
from services.perception.rgcn.training.evaluate import (
    RoomBoxes,
    RoomTruth,
    correlation_error,
    floating_distance,
    largest_overlap,
    pose_correct,
    refinement_figures,
)

GT = RoomBoxes(center=np.array([[1.0, 1.0, 0.5], [3.0, 1.0, 0.5], [3.0, 1.0, 1.25]]), rotation=yaw_matrix(np.zeros(3)),
               extents=np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [0.5, 0.5, 0.5]]))
TRUTH = RoomTruth(boxes=GT, symmetry=["none", "c4", "inf"], correlation=np.eye(3))


def moved(offsets, yaws=(0.0, 0.0, 0.0), scale=1.0) -> RoomBoxes:
    return RoomBoxes(GT.center + np.asarray(offsets, float), yaw_matrix(np.asarray(yaws)), GT.extents * scale)


def test_pose_correct_applies_the_02_bounds_modulo_symmetry():
    assert pose_correct(GT, TRUTH).tolist() == [True, True, True]
    shifted = moved([[0.19, 0, 0], [0.21, 0, 0], [0, 0, 0]])
    assert pose_correct(shifted, TRUTH).tolist() == [True, False, True]
    turned = moved(np.zeros((3, 3)), yaws=(math.radians(25), math.radians(90), math.radians(60)))
    assert pose_correct(turned, TRUTH).tolist() == [False, True, True]  # RE 0.25; c4: 0; inf: 0
    assert pose_correct(moved(np.zeros((3, 3)), scale=1.25), TRUTH).tolist() == [False] * 3  # SE 0.25


def test_overlap_and_floating_figures():
    np.testing.assert_allclose(largest_overlap(GT), [0, 0, 0], atol=1e-9)
    pushed = moved([[1.5, 0, 0], [0, 0, 0], [0, 0, 0]])  # box 0 half into box 1: IoU 1/3
    np.testing.assert_allclose(largest_overlap(pushed), [1 / 3, 1 / 3, 0], rtol=1e-3, atol=1e-9)
    lifted = moved([[0, 0, 0.1], [0, 0, 0.05], [0, 0, 0]])  # box 2 stands on box 1, which now levitates
    np.testing.assert_allclose(floating_distance(lifted, TRUTH), [0.1, 0.05, 0.1], atol=1e-9)


def test_correlation_error_is_off_the_diagonal():
    predicted = np.array([[1.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 0.2]])
    np.testing.assert_allclose(correlation_error(predicted, np.eye(3)), [0.5, 0, 0.5, 0, 0, 0])
    with pytest.raises(ValueError, match="expected two"):
        correlation_error(predicted[:2], np.eye(3))


def test_figures_over_rooms_weigh_objects_alike():
    with_correlation = RoomBoxes(GT.center, GT.rotation, GT.extents, np.full((3, 3), 0.5))
    figures = refinement_figures([(with_correlation, TRUTH), (moved([[0.3, 0, 0], [0, 0, 0], [0, 0, 0]]), TRUTH)])
    assert figures["pa"] == pytest.approx(5 / 6) and figures["n_objects"] == 6
    assert "correlation_mae" not in figures  # the second room has none
    figures = refinement_figures([(with_correlation, TRUTH)])
    assert figures["correlation_mae"] == pytest.approx(0.5) and figures["floating_m"] == pytest.approx(0.0, abs=1e-9)
