"""Losses of the pose network, paper Eq. 1: L = w_r L_r + w_b L_b + w_c L_c (w = 1, 1, 10).

- L_r, rotation: squared L2 (Frobenius) distance between the predicted rotation R and the GT one,
  the minimum over the GT model's symmetries about z (``common.catalog.symmetry_yaws``); for a
  body of revolution ("inf") the GT is first turned about its axis to the best-matching heading,
  so only the tilt counts. For the default head, which scores quarter turns and regresses a
  correction (``pose.net.RotationHead``), the L2 term is on the correction and a cross-entropy
  on the turn is added (:func:`quadrant_rotation_loss`). The box and completion targets are
  taken in the predicted frame snapped to the GT's nearest quarter turn (:func:`pose_loss`).
- L_b, box: a 3D Focal-EIoU loss (Zhang et al. 2021) on axis-aligned boxes: IoU^gamma (detached,
  floored so disjoint boxes still learn) times 1 - IoU + centre distance² / enclosing diagonal² +
  sum over axes of side difference² / enclosing side².
- L_c, completion: the weighted chamfer distance of Eq. 2, whose second term weights each GT
  point q by d(q, P1) / D(P1, Ĉ) (missing regions far from the input count more); the
  ``no-pose-weight`` ablation uses the plain chamfer distance. We average each term over its
  points instead of summing (Eq. 2 sums), so the loss does not grow with the sample counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch

from services.perception.pose.net import PoseNetOutput


@dataclass
class PoseLossConfig:
    """Weights and parameters of Eq. 1 (paper §4.2: w_r, w_b, w_c = 1, 1, 10)."""

    rotation_weight: float = 1.0
    """w_r of Eq. 1."""
    box_weight: float = 1.0
    """w_b of Eq. 1."""
    completion_weight: float = 10.0
    """w_c of Eq. 1."""
    focal_gamma: float = 0.5
    """Exponent of the IoU weight of Focal-EIoU (Zhang et al. 2021 use 0.5)."""
    focal_floor: float = 0.05
    """Smallest IoU in the focal weight, so boxes that do not overlap still get a gradient."""
    pose_weighted_chamfer: bool = True
    """Eq. 2's weighted chamfer; False = plain chamfer (the no-pose-weight ablation)."""


QUARTER_TURNS = torch.tensor([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
"""Yaws under which a box is the same box (its sides permuted), for the box and completion targets."""


def _check_boxes(center: torch.Tensor, size: torch.Tensor, name: str) -> None:
    if center.ndim != 2 or center.shape[-1] != 3 or center.shape != size.shape:
        raise ValueError(f"{name}: expected (B, 3) centre and size, got {tuple(center.shape)} and {tuple(size.shape)}")


def aabb_iou(center_a: torch.Tensor, size_a: torch.Tensor, center_b: torch.Tensor,
             size_b: torch.Tensor) -> torch.Tensor:
    """IoU (B,) of axis-aligned boxes given by centres and full sizes (B, 3)."""
    _check_boxes(center_a, size_a, "a")
    _check_boxes(center_b, size_b, "b")
    low = torch.maximum(center_a - size_a / 2, center_b - size_b / 2)
    high = torch.minimum(center_a + size_a / 2, center_b + size_b / 2)
    intersection = (high - low).clamp(min=0).prod(-1)
    union = size_a.prod(-1) + size_b.prod(-1) - intersection
    return intersection / union.clamp(min=1e-12)


def focal_eiou_loss(center: torch.Tensor, size: torch.Tensor, center_gt: torch.Tensor, size_gt: torch.Tensor,
                    gamma: float = 0.5, floor: float = 0.05) -> torch.Tensor:
    """3D Focal-EIoU (B,) of predicted boxes against GT boxes, centres and full sizes (B, 3)."""
    iou = aabb_iou(center, size, center_gt, size_gt)
    enclosing = (torch.maximum(center + size / 2, center_gt + size_gt / 2)
                 - torch.minimum(center - size / 2, center_gt - size_gt / 2)).clamp(min=1e-9)
    centre_term = ((center - center_gt) ** 2).sum(-1) / (enclosing ** 2).sum(-1)
    side_term = (((size - size_gt) / enclosing) ** 2).sum(-1)
    eiou = 1 - iou + centre_term + side_term
    return iou.detach().clamp(min=floor) ** gamma * eiou


def _rotations_about_z(angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) about +z by ``angle`` (...) radians."""
    cos, sin, zero, one = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([torch.stack([cos, -sin, zero], -1), torch.stack([sin, cos, zero], -1),
                        torch.stack([zero, zero, one], -1)], -2)


def symmetric_rotation_loss(rotation: torch.Tensor, rotation_gt: torch.Tensor, symmetry_yaws: torch.Tensor,
                            continuous: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """L_r (B,) and the GT rotation it was measured against (B, 3, 3).

    ``rotation``, ``rotation_gt``: (B, 3, 3) maps from the normalised world-aligned frame into
    the canonical frame (R = R_object^T). ``symmetry_yaws``: (B, K) yaws mapping each GT model
    onto itself (pad with repeats, 0 first); an object turned by a yaw t is the same, so the
    candidates are Rz(-t) R_gt. ``continuous``: (B,) bool, bodies of revolution, whose candidate
    is Rz(phi) R_gt with the heading phi that best matches ``rotation`` (only tilt remains).
    """
    if rotation.shape != rotation_gt.shape or rotation.shape[1:] != (3, 3):
        raise ValueError(f"expected (B, 3, 3) rotations, got {tuple(rotation.shape)} and {tuple(rotation_gt.shape)}")
    if symmetry_yaws.ndim != 2 or symmetry_yaws.shape[0] != rotation.shape[0] or continuous.shape != rotation.shape[:1]:
        raise ValueError(f"expected (B, K) yaws and (B,) flags, got {tuple(symmetry_yaws.shape)} and {tuple(continuous.shape)}")
    relative = (rotation @ rotation_gt.transpose(1, 2)).detach()
    best_heading = torch.atan2(relative[:, 1, 0] - relative[:, 0, 1], relative[:, 0, 0] + relative[:, 1, 1])
    headings = torch.where(continuous[:, None], best_heading[:, None], -symmetry_yaws.to(rotation.dtype))
    candidates = _rotations_about_z(headings) @ rotation_gt[:, None]
    errors = ((rotation[:, None] - candidates) ** 2).sum((-1, -2))
    best = errors.argmin(dim=1)
    rows = torch.arange(len(best), device=best.device)
    return errors[rows, best], candidates[rows, best]


def quadrant_rotation_loss(residual: torch.Tensor, quadrant_logits: torch.Tensor, rotation_gt: torch.Tensor,
                           symmetry_yaws: torch.Tensor, continuous: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """L_r of a quarter-turn-scoring head (``pose.net.RotationHead``): (L2 (B,), cross-entropy (B,)).

    Each symmetric GT candidate Rz(-t) R_gt (yaw angle a) is a quarter turn k = round(-a / 90°)
    composed with a correction of at most 45°; the L2 term is the symmetric loss of the
    regressed ``residual`` (B, 3, 3) against those corrections, the cross-entropy that of the
    ``quadrant_logits`` (B, 4) against any of the candidates' turns (all four for bodies of
    revolution). Arguments as in :func:`symmetric_rotation_loss`.
    """
    if quadrant_logits.shape != (len(rotation_gt), 4):
        raise ValueError(f"quadrant_logits: expected ({len(rotation_gt)}, 4), got {tuple(quadrant_logits.shape)}")
    gt_angle = torch.atan2(rotation_gt[:, 1, 0], rotation_gt[:, 0, 0])
    yaws = symmetry_yaws.to(rotation_gt.dtype)
    quadrant = torch.round(-(gt_angle[:, None] - yaws) / (math.pi / 2))
    correction, _ = symmetric_rotation_loss(residual, rotation_gt, yaws - quadrant * (math.pi / 2), continuous)
    valid = torch.zeros_like(quadrant_logits, dtype=torch.bool).scatter(1, quadrant.long() % 4, True)
    valid = valid | continuous[:, None]
    log_p = torch.log_softmax(quadrant_logits, dim=1)
    cross_entropy = -torch.logsumexp(log_p.masked_fill(~valid, float("-inf")), dim=1)
    return correction, cross_entropy


def symmetric_targets(target_rotation: torch.Tensor, rotation_gt: torch.Tensor, center_gt: torch.Tensor,
                      extents_gt: torch.Tensor, continuous: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """GT AABB (centre (B, 3), size (B, 3)) in the canonical frame of ``target_rotation``.

    ``center_gt`` and ``extents_gt`` (B, 3) are the GT OBB in the normalised world-aligned frame.
    A discrete symmetry turns the box by a multiple of its symmetry angle, so the sides are
    permuted as |Rz| permutes them; a body of revolution keeps its sides.
    """
    center = (target_rotation @ center_gt[:, :, None])[:, :, 0]
    turn = target_rotation @ rotation_gt.transpose(1, 2)
    turned = (turn.abs() @ extents_gt[:, :, None])[:, :, 0]
    return center, torch.where(continuous[:, None], extents_gt, turned)


def nearest_distances(queries: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """d(q, P) (B, Q) from each query (B, Q, 3) to its nearest point of ``points`` (B, N, 3).

    The nearest point is found without autograd; the gradient flows through the distance to it
    (the same gradient as through the minimum, at a fraction of cdist's backward cost).
    """
    if queries.ndim != 3 or points.ndim != 3 or queries.shape[-1] != 3 or points.shape[-1] != 3:
        raise ValueError(f"expected (B, Q, 3) and (B, N, 3), got {tuple(queries.shape)} and {tuple(points.shape)}")
    with torch.no_grad():
        nearest = torch.cdist(queries, points).argmin(dim=-1)
    closest = torch.gather(points, 1, nearest[..., None].expand(-1, -1, 3))
    return ((queries - closest) ** 2).sum(-1).clamp(min=1e-12).sqrt()


def input_distance_weights(partial: torch.Tensor, complete_gt: torch.Tensor) -> torch.Tensor:
    """Eq. 2's weights (B, K) of the GT points (B, K, 3): d(q, P1) / D(P1, Ĉ), in [0, 1].

    ``partial`` (B, N, 3) is P1 in the same frame. D(P1, Ĉ) = max_q d(q, P1). The weights do not
    change under a rigid motion or a uniform scaling of both sets, so they can be computed once
    per sample, in any frame, before augmentation.
    """
    to_input = nearest_distances(complete_gt, partial).detach()
    return to_input / to_input.amax(dim=1, keepdim=True).clamp(min=1e-9)


def weighted_chamfer_loss(completion: torch.Tensor, complete_gt: torch.Tensor,
                          weights: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 2 (B,), each sum taken as a mean: mean_p d²(p, Ĉ) + mean_q w_q d²(q, C).

    ``completion`` (B, M, 3) is the predicted C, ``complete_gt`` (B, K, 3) the GT Ĉ in the same
    canonical frame, ``weights`` (B, K) the w_q of :func:`input_distance_weights`; None gives
    w_q = 1, the plain chamfer distance (the no-pose-weight ablation).
    """
    first = nearest_distances(completion, complete_gt) ** 2
    second = nearest_distances(complete_gt, completion) ** 2
    if weights is not None:
        if weights.shape != second.shape:
            raise ValueError(f"weights: expected {tuple(second.shape)}, got {tuple(weights.shape)}")
        second = second * weights
    return first.mean(dim=1) + second.mean(dim=1)


class PoseTargets(NamedTuple):
    """Ground truth of a batch, in each sample's normalised world-aligned frame."""

    rotation: torch.Tensor
    """(B, 3, 3) R_gt = R_object^T (world-aligned -> canonical)."""
    center: torch.Tensor
    """(B, 3) GT OBB centre."""
    extents: torch.Tensor
    """(B, 3) GT OBB sides (x width, y depth, z height)."""
    symmetry_yaws: torch.Tensor
    """(B, K) yaws mapping the GT model onto itself, padded with repeats."""
    continuous: torch.Tensor
    """(B,) bool, bodies of revolution."""
    complete: torch.Tensor
    """(B, K, 3) surface sample of the complete GT model."""
    complete_weight: torch.Tensor
    """(B, K) Eq. 2's weight of each complete point (:func:`input_distance_weights`)."""


class PoseLossTerms(NamedTuple):
    total: torch.Tensor
    """() Eq. 1, batch mean."""
    rotation: torch.Tensor
    """() L_r, batch mean."""
    box: torch.Tensor
    """() L_b, batch mean."""
    completion: torch.Tensor
    """() L_c, batch mean."""
    quadrant: torch.Tensor
    """() the quarter-turn cross-entropy inside L_r, batch mean (0 without quarter-turn scores)."""
    iou: torch.Tensor
    """(B,) IoU of the predicted and GT AABBs in the canonical frame (detached)."""


def pose_loss(output: PoseNetOutput, targets: PoseTargets, config: PoseLossConfig | None = None) -> PoseLossTerms:
    """Eq. 1 for a batch; ``output`` must hold the completion (forward with ``complete=True``).

    L_r is :func:`quadrant_rotation_loss` (L2 of the correction + the turn's cross-entropy) when
    the network scores quarter turns, else :func:`symmetric_rotation_loss`. The box and the
    completion are compared in the predicted canonical frame snapped to the nearest quarter turn
    of the GT one (:data:`QUARTER_TURNS`): a box is the same box whichever side is called its
    front, so a wrong front costs L_r, not also the box.
    """
    config = config or PoseLossConfig()
    if output.completion is None:
        raise ValueError("expected an output with the completion (PoseNet(..., complete=True))")
    if output.quadrant_logits is not None and output.residual_rotation is not None:
        rotation_loss, quadrant_loss = quadrant_rotation_loss(output.residual_rotation, output.quadrant_logits,
                                                              targets.rotation, targets.symmetry_yaws,
                                                              targets.continuous)
        rotation_loss = rotation_loss + quadrant_loss
    else:
        rotation_loss, _ = symmetric_rotation_loss(output.rotation, targets.rotation, targets.symmetry_yaws,
                                                   targets.continuous)
        quadrant_loss = torch.zeros_like(rotation_loss)
    _, box_rotation = symmetric_rotation_loss(output.rotation.detach(), targets.rotation,
                                              QUARTER_TURNS.to(targets.rotation).expand(len(targets.rotation), -1),
                                              targets.continuous)
    center_gt, size_gt = symmetric_targets(box_rotation, targets.rotation, targets.center, targets.extents,
                                           targets.continuous)
    box_loss = focal_eiou_loss(output.box_center, output.box_size, center_gt, size_gt,
                               config.focal_gamma, config.focal_floor)
    completion_loss = weighted_chamfer_loss(output.completion, targets.complete @ box_rotation.transpose(1, 2),
                                            targets.complete_weight if config.pose_weighted_chamfer else None)
    total = (config.rotation_weight * rotation_loss + config.box_weight * box_loss
             + config.completion_weight * completion_loss)
    iou = aabb_iou(output.box_center, output.box_size, center_gt, size_gt).detach()
    return PoseLossTerms(total.mean(), rotation_loss.mean(), box_loss.mean(), completion_loss.mean(),
                         quadrant_loss.mean(), iou)
