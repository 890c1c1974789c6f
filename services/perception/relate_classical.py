"""Classical relation-guided optimisation: direct minimisation of the RGCN's loss terms (paper §4.3).

The counterpart of the RGCN (docs/architecture.md): instead of a network that predicts refined boxes, the
boxes themselves are optimised. Each object's box gets a translation (3), a yaw (1) and a
log-scale (3) offset from its input estimate; the objective is the paper's Eq. 4 without the
correlation term (there is nothing to learn here),

    L = ω_v L_v + ω_f L_f + ω_w L_w + λ Σ_i (|Δt_i|² / σ_t² + Δyaw_i² / σ_yaw² + |Δlog s_i|² / σ_s²),

with L_v (Eq. 5) the soft volumetric IoU of every pair of object boxes whose inputs come close,
plus, for each object and each wall slab it approaches, the soft intersection volume over the
object's volume (a wall is a half-space locally: its IoU with a box would be dwarfed by the
wall's own volume); L_f (Eq. 6) the accumulated support distances d_s (Eq. 3) along the support
relations of the input boxes; L_w (Eq. 7) the wall orientation error d_w of every object within
20 cm of a wall; and the quadratic prior that keeps each box near its input — without it, the
optimum would push boxes apart and down. The σ's are the box-noise scales the RGCN is trained
against (:class:`sim.datasets.scene.BoxNoiseConfig`). Adam with a cosine-decayed step, a fixed
number of iterations, on CPU or CUDA; deterministic for a given input.

Before optimising, a box whose facing is unknown and whose depth axis faces a wall it stands
against is turned to have its back to that wall (rooms put furniture backs to walls): the only
facing evidence the classical path has for cabinets, desks and the like. Correlations are Eq. 9
on the refined boxes; support pairs are those of the refined boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.messages import Layout
from common.obb import OBB
from common.relations import (
    CorrelationWeights,
    WallGeometry,
    accumulated_support_distance,
    boxes_of,
    correlation_ground_truth,
    soft_intersection_volume,
    support_parents,
    wall_boxes,
    wall_clearance,
    wall_geometry,
    wall_orientation_error,
    yaw_rotation,
)


@dataclass
class RelateClassicalConfig:
    """Weights (paper Eq. 4), prior and optimiser of the classical relation optimisation."""

    overlap_weight: float = 0.2
    """ω_v of the overlap term L_v (Eq. 4)."""
    support_weight: float = 0.5
    """ω_f of the support term L_f (Eq. 4)."""
    wall_weight: float = 0.1
    """ω_w of the wall orientation term L_w (Eq. 4)."""
    prior_weight: float = 0.01
    """λ of the quadratic prior toward the input boxes."""
    translation_scale_m: float = 0.1
    """σ_t of the prior: the expected error of an input centre, metres."""
    yaw_scale_deg: float = 12.0
    """σ_yaw of the prior: the expected error of an input yaw, degrees."""
    log_scale_scale: float = 0.1
    """σ_s of the prior: the expected error of an input log-extent."""
    wall_adjacency_m: float = 0.2
    """Objects closer than this to a wall are adjacent to it (paper §4.3: 20 cm), metres."""
    wall_thickness_m: float = 0.1
    """Thickness given to the walls' planes for the overlap term, metres."""
    pair_margin_m: float = 0.3
    """Pairs whose input boxes' bounds are farther apart than this are left out of L_v, metres."""
    iou_resolution: int = 10
    """Cells per side of the soft IoU grid (paper: 10³)."""
    iterations: int = 60
    """Adam steps."""
    learning_rate: float = 0.015
    """Initial Adam step (cosine-decayed to 0), in the units of the offsets (m, rad, log)."""
    backs_to_walls: bool = True
    """Turn facing-unknown boxes whose depth axis faces an adjacent wall to have their backs to it."""
    correlation: CorrelationWeights = field(default_factory=CorrelationWeights)
    """Weights of the correlation ground truth (Eq. 9) reported for the refined boxes."""


@dataclass
class RelateResult:
    """Refined boxes and their relations, in input order."""

    obbs: list[OBB]
    correlation: np.ndarray
    """(K, K) float32 Eq. 9 correlations of the refined boxes, 1 on the diagonal."""
    parents: np.ndarray
    """(K,) int64 support parent indices of the refined boxes, -1 = floor."""
    losses: dict[str, float]
    """The objective's terms before and after (``<term>_before``, ``<term>_after``)."""
    implementation: str = ""
    """The implementation that refined the boxes when it is not the requested preset ("" = that preset)."""


def layout_walls(layout: Layout) -> WallGeometry:
    """The layout's walls as arrays with inward normals (probing the floor polygon when given)."""
    p0 = np.array([wall.p0 for wall in layout.walls], dtype=np.float64).reshape(-1, 2)
    p1 = np.array([wall.p1 for wall in layout.walls], dtype=np.float64).reshape(-1, 2)
    height = np.array([wall.height for wall in layout.walls], dtype=np.float64)
    floor = np.asarray(layout.floor, dtype=np.float64).reshape(-1, 2)
    return wall_geometry(p0, p1, height, floor)


def turn_backs_to_walls(yaws: np.ndarray, obbs: list[OBB], walls: WallGeometry, clearance: np.ndarray,
                        adjacency_m: float) -> np.ndarray:
    """Yaws (K,) with facing-unknown boxes turned back-to-wall where their depth axis faces a wall.

    ``clearance`` (K, M) from :func:`common.relations.wall_clearance`. A box qualifies when a wall
    is within ``adjacency_m`` and the box's y-axis is within 45° of that wall's normal; of the two
    yaws (y-axis either way) the one whose -y points into the room is kept.
    """
    turned = yaws.copy()
    for index, box in enumerate(obbs):
        if box.front_known or not len(walls.height):
            continue
        wall = int(np.argmin(clearance[index]))
        if clearance[index, wall] >= adjacency_m:
            continue
        front = np.array([math.sin(yaws[index]), -math.cos(yaws[index])])  # -y of the box, on the floor
        alignment = float(front @ walls.inward[wall])
        if abs(alignment) < math.cos(math.pi / 4):
            continue
        if alignment < 0:
            turned[index] = math.remainder(yaws[index] + math.pi, 2 * math.pi)
    return turned


class ClassicalRelate:
    """The optimiser; holds its config and device."""

    def __init__(self, config: RelateClassicalConfig | None = None, device: str = "cpu"):
        self.config = config or RelateClassicalConfig()
        self.device = device

    def relate(self, obbs: list[OBB], layout: Layout) -> RelateResult:
        """Refine ``obbs`` jointly with the layout (module docstring)."""
        import torch

        config = self.config
        count = len(obbs)
        if count == 0:
            return RelateResult([], np.zeros((0, 0), np.float32), np.zeros(0, np.int64), {})
        walls = layout_walls(layout)
        centres, rotations, extents = boxes_of(obbs)
        yaws = np.array([box.yaw for box in obbs])
        clearance = (wall_clearance(centres, rotations, extents, walls) if len(walls.height)
                     else np.full((count, 0), np.inf))
        if config.backs_to_walls:
            yaws = turn_backs_to_walls(yaws, obbs, walls, clearance, config.wall_adjacency_m)
        rotations = yaw_rotation(yaws)
        parents = support_parents(centres, rotations, extents)
        pairs = _close_pairs(centres, rotations, extents, config.pair_margin_m)
        wall_pairs = np.argwhere(clearance < config.pair_margin_m)
        adjacent = np.argwhere(clearance < config.wall_adjacency_m)

        def tensor(values: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(values, dtype=torch.float32, device=self.device)

        pairs, wall_pairs, adjacent = (torch.as_tensor(a, dtype=torch.long, device=self.device).reshape(-1, 2)
                                       for a in (pairs, wall_pairs, adjacent))
        n_pairs = len(pairs)

        centre0, yaw0, log_extents0 = tensor(centres), tensor(yaws), tensor(np.log(extents))
        wall_centre, wall_rotation, wall_extents = (tensor(a) for a in wall_boxes(walls, layout.floor_z,
                                                                                  config.wall_thickness_m))
        wall_yaw = tensor(walls.yaw)
        offsets = torch.zeros((count, 7), dtype=torch.float32, device=self.device, requires_grad=True)
        scales = tensor(np.array([config.translation_scale_m] * 3 + [math.radians(config.yaw_scale_deg)]
                                 + [config.log_scale_scale] * 3))

        def objective(offsets: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            centre = centre0 + offsets[:, :3]
            rotation = yaw_rotation(yaw0 + offsets[:, 3])
            size = torch.exp(log_extents0 + offsets[:, 4:])
            overlap = centre.new_zeros(())
            if n_pairs + len(wall_pairs):
                # One soft-intersection pass over object pairs and object-wall pairs together.
                first = torch.cat([pairs[:, 0], wall_pairs[:, 0]])
                inter = soft_intersection_volume(
                    centre[first], rotation[first], size[first],
                    torch.cat([centre[pairs[:, 1]], wall_centre[wall_pairs[:, 1]]]),
                    torch.cat([rotation[pairs[:, 1]], wall_rotation[wall_pairs[:, 1]]]),
                    torch.cat([size[pairs[:, 1]], wall_extents[wall_pairs[:, 1]]]), config.iou_resolution)
                volume = size.prod(dim=-1)
                volume_a = volume[first]
                volume_b = volume[pairs[:, 1]]
                iou = inter[:n_pairs] / (volume_a[:n_pairs] + volume_b - inter[:n_pairs])
                overlap = iou.sum() + (inter[n_pairs:] / volume_a[n_pairs:]).sum()
            support = accumulated_support_distance(centre, rotation, size, parents, layout.floor_z).sum()
            wall = centre.new_zeros(())
            if len(adjacent):
                wall = wall_orientation_error(rotation[adjacent[:, 0]], wall_yaw[adjacent[:, 1]]).sum()
            prior = ((offsets / scales) ** 2).sum()
            terms = {"overlap": overlap, "support": support, "wall": wall, "prior": prior}
            total = (config.overlap_weight * overlap + config.support_weight * support + config.wall_weight * wall
                     + config.prior_weight * prior)
            return total, terms

        with torch.no_grad():
            _, before = objective(offsets)
        optimiser = torch.optim.Adam([offsets], lr=config.learning_rate)
        schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(config.iterations, 1))
        for _ in range(config.iterations):
            optimiser.zero_grad()
            total, _ = objective(offsets)
            total.backward()
            optimiser.step()
            schedule.step()
        with torch.no_grad():
            _, after = objective(offsets)
            final = offsets.detach().cpu().numpy()
        refined_centres = centres + final[:, :3]
        refined_yaws = yaws + final[:, 3]
        refined_extents = extents * np.exp(final[:, 4:])
        refined = [OBB.from_yaw(refined_centres[i], math.remainder(refined_yaws[i], 2 * math.pi), refined_extents[i],
                                front_known=obbs[i].front_known) for i in range(count)]
        refined_rotations = yaw_rotation(refined_yaws)
        refined_parents = support_parents(refined_centres, refined_rotations, refined_extents)
        correlation = correlation_ground_truth(refined_centres, refined_rotations, refined_extents, refined_parents,
                                               config.correlation).astype(np.float32)
        losses = {f"{name}_before": float(value) for name, value in before.items()}
        losses.update({f"{name}_after": float(value) for name, value in after.items()})
        return RelateResult(refined, correlation, refined_parents, losses)


def _close_pairs(centres: np.ndarray, rotations: np.ndarray, extents: np.ndarray, margin_m: float) -> np.ndarray:
    """(P, 2) index pairs i < j of boxes whose axis-aligned bounds, grown by ``margin_m``, overlap."""
    reach = (np.abs(rotations) * (extents[:, None, :] / 2)).sum(axis=-1) + margin_m
    gap = np.abs(centres[:, None, :] - centres[None, :, :]) - (reach[:, None, :] + reach[None, :, :])
    close = np.all(gap < 0, axis=-1)
    rows, cols = np.nonzero(np.triu(close, k=1))
    return np.stack([rows, cols], axis=1).astype(np.int64)
