"""Held-out figures of relation refinement: PA, overlap and floating (paper §6.2 metrics; docs/metrics.md).

For a room whose input boxes were refined (by the RGCN, the classical optimisation or not at all)
and whose ground-truth boxes are known object by object:

- PA: the fraction of objects that are pose-correct — TE, RE, SE <= 0.2 (:mod:`sim.metrics`, RE
  modulo the model's symmetry). Objects are paired with their own ground truth (the input boxes
  are noisy copies of it), not matched by Hungarian assignment, and categories are not judged
  (relation refinement does not change them), as in ``recompose bench perception``;
- overlap: the mean over objects of the largest soft IoU (10³) with another object's box;
- floating: the mean over objects of the accumulated support distance d_s (Eq. 3) along the
  support relations of the ground-truth boxes (levitation and penetration both count), metres;
- correlation error, where the boxes come with correlation confidences: the mean absolute
  difference from Eq. 9 evaluated on the ground-truth boxes, over all ordered pairs i != j.

Figures over a set of rooms weigh every object alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.relations import accumulated_support_distance, support_parents
from services.perception.rgcn.scene_graph import object_pair_iou
from sim.metrics import MetricsConfig, rotation_error, scale_error, translation_error


@dataclass
class RoomBoxes:
    """One room's boxes, world or graph frame (the same frame as its ground truth)."""

    center: np.ndarray
    """(N, 3) metres."""
    rotation: np.ndarray
    """(N, 3, 3)."""
    extents: np.ndarray
    """(N, 3) metres."""
    correlation: np.ndarray | None = None
    """(N, N) correlation confidences that came with the boxes, if any."""


@dataclass
class RoomTruth:
    """What the figures compare a room's boxes with."""

    boxes: RoomBoxes
    """Ground-truth boxes, same frame and order."""
    symmetry: list[str]
    """Per object: its model's rotational symmetry."""
    floor_z: float = 0.0
    """Floor height in the boxes' frame, metres."""
    correlation: np.ndarray | None = None
    """(N, N) Eq. 9 on the ground-truth boxes."""


def pose_correct(boxes: RoomBoxes, truth: RoomTruth, threshold: float = MetricsConfig.pose_threshold) -> np.ndarray:
    """(N,) bool: TE, RE, SE <= ``threshold`` against each object's own ground truth."""
    gt = truth.boxes
    if boxes.center.shape != gt.center.shape:
        raise ValueError(f"boxes: expected {gt.center.shape} centres, got {boxes.center.shape}")
    correct = np.ones(len(gt.center), dtype=bool)
    for index in range(len(gt.center)):
        errors = (translation_error(boxes.center[index], gt.center[index]),
                  rotation_error(boxes.rotation[index], gt.rotation[index], truth.symmetry[index]),
                  scale_error(boxes.extents[index], gt.extents[index]))
        correct[index] &= max(errors) <= threshold
    return correct


def largest_overlap(boxes: RoomBoxes) -> np.ndarray:
    """(N,) each box's largest soft IoU with another box."""
    if len(boxes.center) < 2:
        return np.zeros(len(boxes.center))
    return object_pair_iou(boxes.center, boxes.rotation, boxes.extents).max(axis=1)


def floating_distance(boxes: RoomBoxes, truth: RoomTruth) -> np.ndarray:
    """(N,) accumulated support distance d_s (Eq. 3) of each box along the ground truth's support relations."""
    gt = truth.boxes
    parents = support_parents(gt.center, gt.rotation, gt.extents)
    return np.asarray(accumulated_support_distance(boxes.center, boxes.rotation, boxes.extents, parents,
                                                   truth.floor_z), dtype=np.float64)


def correlation_error(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(N (N - 1),) absolute differences of two (N, N) correlation matrices off the diagonal."""
    if predicted.shape != target.shape or predicted.ndim != 2 or predicted.shape[0] != predicted.shape[1]:
        raise ValueError(f"expected two (N, N) matrices, got {predicted.shape} and {target.shape}")
    off_diagonal = ~np.eye(len(target), dtype=bool)
    return np.abs(np.asarray(predicted, np.float64) - target)[off_diagonal]


def refinement_figures(rooms: list[tuple[RoomBoxes, RoomTruth]]) -> dict[str, float]:
    """PA, mean overlap and mean floating (module docstring) over rooms and the object count; the
    mean correlation error ``correlation_mae`` too when every room has predicted and true correlations."""
    correct, overlap, floating, correlation = [], [], [], []
    for boxes, truth in rooms:
        if len(truth.boxes.center) == 0:
            continue
        correct.append(pose_correct(boxes, truth))
        overlap.append(largest_overlap(boxes))
        floating.append(floating_distance(boxes, truth))
        if boxes.correlation is not None and truth.correlation is not None:
            correlation.append(correlation_error(boxes.correlation, truth.correlation))
    if not correct:
        return {"pa": float("nan"), "overlap": float("nan"), "floating_m": float("nan"), "n_objects": 0}
    figures = {"pa": float(np.concatenate(correct).mean()), "overlap": float(np.concatenate(overlap).mean()),
               "floating_m": float(np.concatenate(floating).mean()), "n_objects": int(sum(len(c) for c in correct))}
    if len(correlation) == len(correct):
        figures["correlation_mae"] = float(np.concatenate(correlation).mean())
    return figures
