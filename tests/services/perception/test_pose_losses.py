"""Losses of Eq. 1 (services/perception/pose/training/losses.py) against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from services.perception.pose.net import PoseNetOutput
from services.perception.pose.training.losses import (
    PoseLossConfig,
    PoseTargets,
    aabb_iou,
    focal_eiou_loss,
    input_distance_weights,
    pose_loss,
    quadrant_rotation_loss,
    symmetric_rotation_loss,
    symmetric_targets,
    weighted_chamfer_loss,
)


def yaw(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tilt(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


C2_YAWS = torch.tensor([[0.0, math.pi, 0.0, math.pi]])
NONE_YAWS = torch.zeros(1, 4)


def test_half_turn_of_a_two_fold_model_costs_nothing():
    object_rotation = yaw(0.4)
    truth = object_rotation.T[None]
    turned = (object_rotation @ yaw(math.pi)).T[None]  # the same c2 object, seen turned by 180°
    loss, target = symmetric_rotation_loss(turned, truth, C2_YAWS, torch.tensor([False]))
    assert loss.item() == pytest.approx(0.0, abs=1e-10)
    assert torch.allclose(target, turned, atol=1e-6)
    # without the symmetry it is ||I - Rz(pi)||_F^2 = 2^2 + 2^2 = 8
    loss, _ = symmetric_rotation_loss(turned, truth, NONE_YAWS, torch.tensor([False]))
    assert loss.item() == pytest.approx(8.0, abs=1e-5)


def test_body_of_revolution_counts_only_tilt():
    truth = torch.eye(3)[None]
    continuous = torch.tensor([True])
    loss, _ = symmetric_rotation_loss(yaw(2.1)[None], truth, NONE_YAWS, continuous)
    assert loss.item() == pytest.approx(0.0, abs=1e-6)
    angle = 0.3  # ||Rx(a) - I||^2 = 2 (cos a - 1)^2 + 2 sin^2 a = 4 (1 - cos a)
    loss, _ = symmetric_rotation_loss(tilt(angle)[None], truth, NONE_YAWS, continuous)
    assert loss.item() == pytest.approx(4 * (1 - math.cos(angle)), rel=1e-5)


def test_quarter_turn_of_a_four_fold_model_permutes_the_target_sides():
    truth = torch.eye(3)[None]
    predicted = yaw(-math.pi / 2)[None]  # = Rz(-pi/2) R_gt, a candidate of the c4 model
    four_fold = torch.tensor([[0.0, math.pi / 2, math.pi, 3 * math.pi / 2]])
    loss, target = symmetric_rotation_loss(predicted, truth, four_fold, torch.tensor([False]))
    assert loss.item() == pytest.approx(0.0, abs=1e-10)
    center, size = symmetric_targets(target, truth, torch.tensor([[0.1, 0.0, 0.2]]), torch.tensor([[1.0, 2.0, 3.0]]),
                                     torch.tensor([False]))
    assert torch.allclose(center, torch.tensor([[0.0, -0.1, 0.2]]), atol=1e-6)  # Rz(-90°) (0.1, 0, 0.2)
    assert torch.allclose(size, torch.tensor([[2.0, 1.0, 3.0]]), atol=1e-6)


def test_rotation_loss_checks_shapes():
    with pytest.raises(ValueError, match="rotations"):
        symmetric_rotation_loss(torch.eye(3)[None], torch.eye(3)[None].expand(2, 3, 3), NONE_YAWS, torch.tensor([False]))


def test_aabb_iou_of_shifted_cubes():
    # cubes of side 2, shifted by 1 along x: intersection 1 x 2 x 2 = 4, union 8 + 8 - 4 = 12
    iou = aabb_iou(torch.zeros(1, 3), torch.full((1, 3), 2.0), torch.tensor([[1.0, 0, 0]]), torch.full((1, 3), 2.0))
    assert iou.item() == pytest.approx(1 / 3)


def test_focal_eiou_of_shifted_cubes():
    # IoU 1/3; enclosing box 3 x 2 x 2: diagonal^2 = 17, centre distance^2 = 1, equal sides
    # -> EIoU = 1 - 1/3 + 1/17; focal weight IoU^0.5
    loss = focal_eiou_loss(torch.zeros(1, 3), torch.full((1, 3), 2.0), torch.tensor([[1.0, 0, 0]]), torch.full((1, 3), 2.0))
    assert loss.item() == pytest.approx((1 / 3) ** 0.5 * (1 - 1 / 3 + 1 / 17), rel=1e-6)


def test_focal_eiou_of_boxes_of_other_sizes():
    # same centre, sides 1 x 1 x 1 vs 2 x 1 x 1: IoU 1/2, enclosing 2 x 1 x 1, side term (1/2)^2
    loss = focal_eiou_loss(torch.zeros(1, 3), torch.ones(1, 3), torch.zeros(1, 3), torch.tensor([[2.0, 1, 1]]))
    assert loss.item() == pytest.approx(0.5 ** 0.5 * (1 - 0.5 + 0.25), rel=1e-6)


def test_focal_eiou_gradient_shrinks_a_box_too_large_and_floors_disjoint_boxes():
    size = torch.tensor([[3.0, 1.0, 1.0]], requires_grad=True)
    focal_eiou_loss(torch.zeros(1, 3), size, torch.zeros(1, 3), torch.ones(1, 3)).sum().backward()
    assert size.grad[0, 0] > 0
    center = torch.tensor([[5.0, 0.0, 0.0]], requires_grad=True)  # no overlap: IoU 0, weight floored
    loss = focal_eiou_loss(center, torch.ones(1, 3), torch.zeros(1, 3), torch.ones(1, 3), floor=0.05)
    loss.sum().backward()
    assert loss.item() > 0 and center.grad[0, 0] > 0


def test_weighted_chamfer_by_hand():
    partial = torch.tensor([[[0.0, 0, 0]]])
    truth = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    completion = torch.tensor([[[0.0, 0, 0], [2.5, 0, 0]]])
    # first term: d^2 of the completion to the GT: (0 + 0.25) / 2 = 0.125
    # second: d(q, P1) = 0, 1, 2 -> weights 0, 1/2, 1 (D = 2); d^2(q, C) = 0, 1, 0.25
    #   -> (0 + 0.5 + 0.25) / 3 = 0.25
    weights = input_distance_weights(partial, truth)
    assert weights[0].tolist() == pytest.approx([0.0, 0.5, 1.0], abs=1e-6)
    assert weighted_chamfer_loss(completion, truth, weights).item() == pytest.approx(0.375)
    # plain chamfer: 0.125 + (0 + 1 + 0.25) / 3
    plain = weighted_chamfer_loss(completion, truth)
    assert plain.item() == pytest.approx(0.125 + 1.25 / 3)


def test_chamfer_gradient_pulls_the_completion_onto_the_shape():
    completion = torch.tensor([[[0.0, 0, 0], [2.5, 0, 0]]], requires_grad=True)
    truth = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    weighted_chamfer_loss(completion, truth, torch.tensor([[0.0, 0.5, 1.0]])).sum().backward()
    assert completion.grad[0, 1, 0] > 0  # move the far point toward x = 2


def test_pose_loss_is_eq1_with_weights_1_1_10():
    rotation = torch.eye(3)[None]
    canonical = torch.tensor([[[0.5, 0.0, 0.0]]])
    completion = torch.tensor([[[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]]])
    output = PoseNetOutput(rotation=yaw(0.2)[None], residual_rotation=None, quadrant_logits=None,
                           canonical_points=canonical @ yaw(0.2).T,
                           box_center=torch.zeros(1, 3), box_size=torch.ones(1, 3), feature=torch.zeros(1, 4),
                           completion=completion)
    targets = PoseTargets(rotation=rotation, center=torch.tensor([[0.1, 0.0, 0.0]]), extents=torch.tensor([[1.0, 1.0, 0.5]]),
                          symmetry_yaws=NONE_YAWS, continuous=torch.tensor([False]),
                          complete=torch.tensor([[[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [0.0, 0.5, 0.0]]]),
                          complete_weight=torch.tensor([[0.0, 1.0, 0.7]]))
    terms = pose_loss(output, targets, PoseLossConfig())
    assert terms.rotation.item() == pytest.approx(4 * (1 - math.cos(0.2)), rel=1e-5)
    assert terms.total.item() == pytest.approx(terms.rotation.item() + terms.box.item() + 10 * terms.completion.item(),
                                               rel=1e-6)
    assert terms.completion.item() > 0 and terms.box.item() > 0
    # the completion term is Eq. 2 with the given weights: only (0, 0.5, 0) is missed, weight 0.7, d^2 0.5
    assert terms.completion.item() == pytest.approx(0.7 * 0.5 / 3, rel=1e-5)
    plain = pose_loss(output, targets, PoseLossConfig(pose_weighted_chamfer=False))
    assert plain.completion.item() == pytest.approx(0.5 / 3, rel=1e-5)
    with pytest.raises(ValueError, match="completion"):
        pose_loss(output._replace(completion=None), targets)


def test_quadrant_loss_splits_a_heading_into_a_quarter_turn_and_a_correction():
    truth = yaw(-math.pi / 2 + 0.1)[None]  # R = Rz(a), a = -90° + 0.1: quarter turn 1, correction 0.1
    logits = torch.tensor([[0.0, 2.0, 0.0, 0.0]])
    l2, cross_entropy = quadrant_rotation_loss(torch.eye(3)[None], logits, truth, NONE_YAWS, torch.tensor([False]))
    assert l2.item() == pytest.approx(4 * (1 - math.cos(0.1)), rel=1e-5)
    assert cross_entropy.item() == pytest.approx(-math.log(math.exp(2) / (math.exp(2) + 3)), rel=1e-6)
    # a two-fold model is right with either turn 1 or turn 3
    _, cross_entropy = quadrant_rotation_loss(yaw(0.1)[None], logits, truth, C2_YAWS, torch.tensor([False]))
    assert cross_entropy.item() == pytest.approx(-math.log((math.exp(2) + 1) / (math.exp(2) + 3)), rel=1e-6)
    # a body of revolution: every turn and every correction is right
    l2, cross_entropy = quadrant_rotation_loss(yaw(0.7)[None], logits, truth, NONE_YAWS, torch.tensor([True]))
    assert l2.item() == pytest.approx(0.0, abs=1e-6) and cross_entropy.item() == pytest.approx(0.0, abs=1e-6)


def test_a_wrong_front_costs_the_rotation_not_the_box():
    truth = torch.eye(3)[None]
    predicted = yaw(-math.pi / 2)  # a quarter turn off the GT of a model without symmetry
    canonical = torch.tensor([[[0.5, 0.0, 0.0]]])
    targets = PoseTargets(rotation=truth, center=torch.tensor([[0.1, 0.0, 0.0]]), extents=torch.tensor([[1.0, 0.5, 0.4]]),
                          symmetry_yaws=NONE_YAWS, continuous=torch.tensor([False]),
                          complete=torch.tensor([[[0.5, 0.0, 0.0]]]), complete_weight=torch.ones(1, 1))
    # the GT box as seen in the predicted frame: centre Rz(-90°) (0.1, 0, 0), sides swapped
    output = PoseNetOutput(rotation=predicted[None], residual_rotation=torch.eye(3)[None],
                           quadrant_logits=torch.tensor([[0.0, 5.0, 0.0, 0.0]]), canonical_points=canonical,
                           box_center=torch.tensor([[0.0, -0.1, 0.0]]), box_size=torch.tensor([[0.5, 1.0, 0.4]]),
                           feature=torch.zeros(1, 4), completion=torch.tensor([[[0.0, -0.5, 0.0]]]))
    terms = pose_loss(output, targets)
    assert terms.iou.item() == pytest.approx(1.0) and terms.box.item() == pytest.approx(0.0, abs=1e-6)
    assert terms.completion.item() == pytest.approx(0.0, abs=1e-9)
    assert terms.quadrant.item() > 4  # the turn scored best (1) is wrong (0)
    assert terms.total.item() == pytest.approx(terms.rotation.item(), rel=1e-6)
