"""The Scan2CAD benchmark's alignment accuracy on hand-made scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import yaw_matrix
from sim.scan2cad_metrics import (
    AlignedObject,
    alignment_accuracy,
    alignment_rotation_error_deg,
    alignment_scale_error,
)


def _placed(object_id, category="chair", xy=(0.0, 0.0), yaw=0.0, extents=(0.5, 0.5, 0.9), symmetry="none"):
    return AlignedObject(id=object_id, category=category, translation=[xy[0], xy[1], 0.45], rotation=yaw_matrix(yaw),
                         extents=extents, symmetry=symmetry)


TRUTH = [_placed("chair", xy=(1.0, 0.0), yaw=0.3), _placed("table", "table", xy=(0.0, 2.0), extents=(1.2, 0.8, 0.75),
                                                           symmetry="c2"),
         _placed("lamp", "lamp", xy=(-1.0, -1.0), extents=(0.3, 0.3, 1.6), symmetry="inf")]


def test_a_perfect_prediction_aligns_everything():
    result = alignment_accuracy(TRUTH, TRUTH)
    assert (result.instance_accuracy, result.class_accuracy, result.n_gt, result.n_pred) == (1.0, 1.0, 3, 3)
    assert [a.pred_id for a in result.alignments] == ["chair", "table", "lamp"]
    assert result.alignments[0].translation_error_m == 0.0 and result.alignments[0].rotation_error_deg == 0.0


def test_a_25_cm_offset_fails_and_a_15_cm_one_passes():
    far = alignment_accuracy(TRUTH[:1], [_placed("p", xy=(1.25, 0.0), yaw=0.3)])
    near = alignment_accuracy(TRUTH[:1], [_placed("p", xy=(1.15, 0.0), yaw=0.3)])
    assert far.instance_accuracy == 0.0 and far.alignments[0].pred_id is None
    assert near.instance_accuracy == 1.0 and near.alignments[0].translation_error_m == pytest.approx(0.15)


def test_a_half_turn_passes_for_a_two_fold_symmetric_model_only():
    table = TRUTH[1]
    turned = _placed("p", "table", xy=(0.0, 2.0), yaw=math.pi, extents=(1.2, 0.8, 0.75))
    assert alignment_accuracy([table], [turned]).instance_accuracy == 1.0
    asymmetric = AlignedObject(id="table", category="table", translation=table.translation, rotation=table.rotation,
                               extents=table.extents, symmetry="none")
    result = alignment_accuracy([asymmetric], [turned])
    assert result.instance_accuracy == 0.0
    assert alignment_rotation_error_deg(turned.rotation, asymmetric.rotation) == pytest.approx(180.0)


def test_rotation_error_is_the_full_angle_up_to_the_symmetry():
    assert alignment_rotation_error_deg(yaw_matrix(0.5), yaw_matrix(0.2)) == pytest.approx(math.degrees(0.3))
    assert alignment_rotation_error_deg(yaw_matrix(math.pi / 2 + 0.1), np.eye(3), "c4") == pytest.approx(
        math.degrees(0.1))
    # a body of revolution: the benchmark's 36 samples of the turn leave at most 5°
    assert alignment_rotation_error_deg(yaw_matrix(1.234), np.eye(3), "inf") <= 5.0 + 1e-9
    tilted = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # 90° about x: no symmetry helps
    assert alignment_rotation_error_deg(tilted, np.eye(3), "inf") == pytest.approx(90.0)


def test_scale_error_is_the_mean_ratio_off_one():
    assert alignment_scale_error(np.array([1.1, 1.0, 0.9]), np.ones(3)) == pytest.approx(0.0)
    assert alignment_scale_error(np.array([1.3, 1.3, 1.3]), np.ones(3)) == pytest.approx(0.3)
    stretched = _placed("p", xy=(1.0, 0.0), yaw=0.3, extents=(0.5 * 1.25, 0.5 * 1.25, 0.9 * 1.25))
    assert alignment_accuracy(TRUTH[:1], [stretched]).instance_accuracy == 0.0


def test_the_category_must_match():
    wrong = _placed("p", "sofa", xy=(1.0, 0.0), yaw=0.3)
    assert alignment_accuracy(TRUTH[:1], [wrong]).instance_accuracy == 0.0


def test_each_truth_is_matched_once_and_averages_differ_by_class():
    truth = [_placed("a", xy=(0.0, 0.0)), _placed("b", xy=(3.0, 0.0)), _placed("c", xy=(6.0, 0.0)),
             _placed("t", "table", xy=(0.0, 5.0))]
    twice = [_placed("p1", xy=(0.05, 0.0)), _placed("p2", xy=(0.0, 0.05)), _placed("p3", xy=(3.0, 0.0))]
    result = alignment_accuracy(truth, twice)
    assert [a.pred_id for a in result.alignments] == ["p1", "p3", None, None]  # p2 finds "a" taken
    assert result.instance_accuracy == pytest.approx(2 / 4)
    assert result.per_class == {"chair": {"n_good": 2, "n_total": 3, "accuracy": pytest.approx(2 / 3)},
                                "table": {"n_good": 0, "n_total": 1, "accuracy": 0.0}}
    assert result.class_accuracy == pytest.approx((2 / 3 + 0.0) / 2)


def test_predictions_take_the_first_truth_they_align_to_in_order():
    truth = [_placed("a", xy=(0.0, 0.0)), _placed("b", xy=(0.15, 0.0))]
    result = alignment_accuracy(truth, [_placed("p", xy=(0.1, 0.0))])  # closer to b, aligned to a: a is first
    assert [a.pred_id for a in result.alignments] == ["p", None]


def test_no_truth_gives_no_figures():
    result = alignment_accuracy([], [_placed("p")])
    assert (result.instance_accuracy, result.class_accuracy, result.n_pred) == (None, None, 1)
    assert result.to_dict()["protocol"] == "scan2cad"


def test_bad_objects_are_refused():
    with pytest.raises(ValueError, match="extents: expected positive"):
        _placed("x", extents=(0.5, 0.0, 1.0))
    with pytest.raises(ValueError, match="symmetry: expected one of"):
        _placed("x", symmetry="__SYM_ROTATE_UP_2")
    with pytest.raises(ValueError, match=r"translation: expected finite \(3,\)"):
        AlignedObject(id="x", category="chair", translation=[0, 0], rotation=np.eye(3), extents=[1, 1, 1])
