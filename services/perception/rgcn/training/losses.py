"""The RGCN training loss: paper Eq. 4 plus a corner data term (paper §4.3, Eqs. 3-9).

L = ω_v L_v + ω_f L_f + ω_w L_w + ω_c L_c + ω_d L_d on the refined boxes of a batch:

- L_v (Eq. 5): soft volumetric IoU (10³, :func:`common.relations.soft_iou`) of every pair of
  objects, plus for each object and each wall (and the floor) — thin boxes behind their planes —
  the soft intersection volume over the object's volume: locally a wall is a half-space, and its
  IoU with a box would be dwarfed by the wall's own volume (the classical optimisation,
  :mod:`services.perception.relate_classical`, does the same). Only pairs whose axis-aligned
  bounds meet are integrated (the others are exactly 0 with zero gradient).
- L_f (Eq. 6): the accumulated support distance d_s of each object (Eq. 3,
  :func:`common.relations.accumulated_support_distance`) along the support relations of the
  *ground-truth* boxes — the relations the refined boxes must satisfy.
- L_w (Eq. 7): the wall orientation error d_w of each object within 20 cm of a wall (adjacency
  from the ground-truth boxes).
- L_c (Eq. 8): binary cross-entropy of the predicted correlations against Eq. 9 evaluated on the
  ground-truth boxes (soft targets in (0, 1]), over ordered pairs i != j.
- L_d (ours): mean absolute error of the 8 refined corners against the ground-truth corners,
  metres. Eq. 4 has no data term: every physically valid arrangement minimises it, and its
  gradients push overlapping boxes apart and floating ones down regardless of where the objects
  really are; the corner term ties the refinement to the room. At the ground truth all Eq. 4 terms
  vanish (no collisions, supported, aligned), so the terms agree at the optimum.

Sums of Eqs. 5-7 are taken per graph and divided by its object count, then averaged over the
batch, so graphs of different sizes weigh alike; L_c and L_d are means.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from common.relations import (
    accumulated_support_distance,
    adjacent_walls,
    box_corners,
    correlation_ground_truth,
    soft_intersection_volume,
    soft_iou,
    support_parents,
    wall_orientation_error,
)
from services.perception.rgcn.net import RGCNOutput
from services.perception.rgcn.scene_graph import (
    GraphBatch,
    LayoutBoxes,
    Room,
    SceneGraph,
    SceneGraphConfig,
    graph_walls,
    layout_boxes,
)


@dataclass(frozen=True)
class SceneLossConfig:
    """Weights of the scene loss (paper Eq. 4 defaults) and of our corner data term."""

    overlap_weight: float = 0.2
    """ω_v, on the overlap IoUs (Eq. 5)."""
    support_weight: float = 0.5
    """ω_f, on the accumulated support distances, metres (Eq. 6)."""
    wall_weight: float = 0.1
    """ω_w, on the wall orientation errors, radians (Eq. 7)."""
    correlation_weight: float = 0.2
    """ω_c, on the correlation cross-entropy (Eq. 8)."""
    corner_weight: float = 1.0
    """ω_d, on the mean absolute corner error, metres (ours; module docstring)."""
    wall_adjacency_m: float = 0.2
    """Objects closer than this to a wall get its orientation term (paper: 20 cm), metres."""


@dataclass
class SceneTargets:
    """Ground truth of one graph, graph frame (numpy), what the loss compares with."""

    center: np.ndarray
    """(N, 3) GT centres."""
    rotation: np.ndarray
    """(N, 3, 3) GT rotations."""
    extents: np.ndarray
    """(N, 3) GT extents."""
    parents: np.ndarray
    """(N,) support parent of each GT box (-1: floor)."""
    correlation: np.ndarray
    """(N, N) Eq. 9 on the GT boxes."""
    wall_yaw: np.ndarray
    """(M,) wall headings, radians."""
    wall_adjacent: np.ndarray
    """(N, M) bool, GT box within ``wall_adjacency_m`` of the wall."""
    layout: LayoutBoxes
    """Walls and floor as boxes (overlap terms)."""


def scene_targets(gt_room: Room, graph: SceneGraph, graph_config: SceneGraphConfig,
                  loss_config: SceneLossConfig) -> SceneTargets:
    """The targets of ``graph`` from the room with ground-truth boxes (same objects, same walls)."""
    if len(gt_room.center) != graph.n_objects:
        raise ValueError(f"gt_room: expected {graph.n_objects} objects, got {len(gt_room.center)}")
    center = gt_room.center - graph.origin
    rotation, extents = gt_room.rotation, gt_room.extents
    walls = graph_walls(gt_room, graph.origin)
    boxes = layout_boxes(gt_room, graph.origin, graph_config)
    return SceneTargets(
        center=center, rotation=rotation, extents=extents, parents=support_parents(center, rotation, extents),
        correlation=correlation_ground_truth(center, rotation, extents), wall_yaw=walls.yaw,
        wall_adjacent=adjacent_walls(center, rotation, extents, walls, loss_config.wall_adjacency_m), layout=boxes)


def _bounds_meet(center_a: torch.Tensor, rotation_a: torch.Tensor, extents_a: torch.Tensor, center_b: torch.Tensor,
                 rotation_b: torch.Tensor, extents_b: torch.Tensor) -> torch.Tensor:
    """(...,) bool: the axis-aligned bounds of the two boxes overlap (no gradient)."""
    with torch.no_grad():
        reach_a = (rotation_a.abs() * (extents_a.unsqueeze(-2) / 2)).sum(-1)
        reach_b = (rotation_b.abs() * (extents_b.unsqueeze(-2) / 2)).sum(-1)
        return ((center_a - center_b).abs() < reach_a + reach_b).all(dim=-1)


def _pair_overlap(center_a: torch.Tensor, rotation_a: torch.Tensor, extents_a: torch.Tensor, center_b: torch.Tensor,
                  rotation_b: torch.Tensor, extents_b: torch.Tensor, resolution: int, of_a: bool = False) -> torch.Tensor:
    """Sum over box pairs (P, ...) whose bounds meet of their soft IoU, or (``of_a``) intersection over a's volume."""
    meet = _bounds_meet(center_a, rotation_a, extents_a, center_b, rotation_b, extents_b)
    if not bool(meet.any()):
        return center_a.sum() * 0
    boxes = (center_a[meet], rotation_a[meet], extents_a[meet], center_b[meet], rotation_b[meet], extents_b[meet])
    if of_a:
        return (soft_intersection_volume(*boxes, resolution) / boxes[2].prod(dim=-1)).sum()
    return soft_iou(*boxes, resolution).sum()


def _as_tensor(values: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(np.asarray(values), dtype=like.dtype, device=like.device)


def graph_loss_terms(center: torch.Tensor, rotation: torch.Tensor, extents: torch.Tensor, correlation_logit: torch.Tensor,
                     targets: SceneTargets, config: SceneLossConfig, resolution: int = 10) -> dict[str, torch.Tensor]:
    """The loss terms (module docstring) of one graph's refined boxes (N, ...) and logits (N, N)."""
    count = len(targets.center)
    if center.shape != (count, 3) or correlation_logit.shape != (count, count):
        raise ValueError(f"expected ({count}, 3) centres and ({count}, {count}) logits, "
                         f"got {tuple(center.shape)} and {tuple(correlation_logit.shape)}")
    per_object = 1.0 / max(count, 1)
    rows, cols = np.triu_indices(count, k=1)
    overlap = _pair_overlap(center[rows], rotation[rows], extents[rows], center[cols], rotation[cols], extents[cols],
                            resolution)
    n_walls = len(targets.wall_yaw)
    if n_walls:
        objects, walls = np.repeat(np.arange(count), n_walls), np.tile(np.arange(n_walls), count)
        overlap = overlap + _pair_overlap(center[objects], rotation[objects], extents[objects],
                                          _as_tensor(targets.layout.wall_center[walls], center),
                                          _as_tensor(targets.layout.wall_rotation[walls], center),
                                          _as_tensor(targets.layout.wall_extents[walls], center), resolution, of_a=True)
    floor = (_as_tensor(targets.layout.floor_center, center).expand(count, 3),
             _as_tensor(np.eye(3), center).expand(count, 3, 3), _as_tensor(targets.layout.floor_extents, center).expand(count, 3))
    overlap = overlap + _pair_overlap(center, rotation, extents, *floor, resolution, of_a=True)
    support = accumulated_support_distance(center, rotation, extents, targets.parents, 0.0).sum()
    adjacent = np.nonzero(targets.wall_adjacent)
    wall = wall_orientation_error(rotation[adjacent[0]], _as_tensor(targets.wall_yaw[adjacent[1]], center)).sum()
    off_diagonal = ~torch.eye(count, dtype=torch.bool, device=center.device)
    target_correlation = _as_tensor(targets.correlation, center).clamp(0.0, 1.0)
    correlation = F.binary_cross_entropy_with_logits(correlation_logit[off_diagonal], target_correlation[off_diagonal]) \
        if count > 1 else center.sum() * 0
    gt_corners = box_corners(_as_tensor(targets.center, center), _as_tensor(targets.rotation, center),
                             _as_tensor(targets.extents, center))
    corner = (box_corners(center, rotation, extents) - gt_corners).abs().mean()
    return {"overlap": overlap * per_object, "support": support * per_object, "wall": wall * per_object,
            "correlation": correlation, "corner": corner}


def scene_loss(output: RGCNOutput, batch: GraphBatch, targets: list[SceneTargets], config: SceneLossConfig,
               resolution: int = 10) -> tuple[torch.Tensor, dict[str, float]]:
    """The weighted loss (module docstring) of a batch and each term's batch mean (for logging)."""
    if len(targets) != batch.object_mask.shape[0]:
        raise ValueError(f"targets: expected {batch.object_mask.shape[0]}, got {len(targets)}")
    weights = {"overlap": config.overlap_weight, "support": config.support_weight, "wall": config.wall_weight,
               "correlation": config.correlation_weight, "corner": config.corner_weight}
    sums = dict.fromkeys(weights, 0.0)
    for index, target in enumerate(targets):
        count = len(target.center)
        if count == 0:
            continue
        terms = graph_loss_terms(output.center[index, :count], output.rotation[index, :count],
                                 output.extents[index, :count], output.correlation_logit[index, :count, :count],
                                 target, config, resolution)
        for name, value in terms.items():
            sums[name] = sums[name] + value
    means = {name: value / len(targets) for name, value in sums.items()}
    total = sum(weights[name] * means[name] for name in weights)
    return total, {name: float(value.detach()) if torch.is_tensor(value) else float(value) for name, value in means.items()}
