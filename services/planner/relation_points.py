"""Relation interest points: groups of related objects whose current poses break their relations
(paper §5.1, "Relation point").

Edges join object pairs.

- A *support* edge (child on parent, from the relation step) has support confidence 1 and a
  support deviation that grows with the child's support distance to its parent (SD of Eq. 3,
  :func:`common.relations.support_distance`: the gap or overlap between the parent's top face and
  the child's bottom), reaching 1 at ``support_scale_m``.
- A *correlation* edge joins a pair whose correlation confidence (predicted by the relation step,
  or Eq. 9 on the current boxes for the explicit-relations ablation) is at least
  ``correlation_threshold``. Correlated objects are "close-by or aligned" (§4.3), so its deviation
  is how far the pair is from being aligned: the smallest turn that makes the two boxes parallel
  or perpendicular (measured as d_w of Eq. 7, against the other box's heading), reaching 1 at 45°.

An edge's deviation is the sum of both, capped at 1; its relation confidence is
1 - (1 - support)(1 - correlation). Edges with deviation > 0.5 are relation edges. Groups are
formed greedily by relation confidence: the most confident free edge opens a group, then further
edges (most confident first) that touch the group join while it has at most 4 objects; the
group's objects and their edges are then used up. Each group gives one relation point: the mean
of its edges' midpoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common import relations
from common.obb import OBB


@dataclass
class RelationPointConfig:
    """Relation interest points."""

    deviation_threshold: float = 0.5
    """Edges deviating more than this are relation edges (paper §5.1)."""
    max_group_objects: int = 4
    """At most this many objects per group (paper §5.1)."""
    correlation_threshold: float = 0.5
    """Pairs at least this correlated are supposed to hold their relation."""
    support_scale_m: float = 0.1
    """Support distance at which the support deviation reaches 1, metres."""
    misalignment_scale_deg: float = 45.0
    """Turn off parallel/perpendicular at which the correlation deviation reaches 1, degrees."""
    boxes: str = "estimate"
    """Whose boxes the deviations are measured on: "estimate", the pose expert's, before the
    relation-guided optimisation (the relations still uncertain: what the optimisation has to
    pull into place), or "refined", after it (what it could not)."""

    def __post_init__(self) -> None:
        if self.boxes not in ("estimate", "refined"):
            raise ValueError(f"relations.boxes: expected estimate or refined, got {self.boxes!r}")


@dataclass
class RelationEdge:
    """One edge of the relation graph."""

    a: int
    b: int
    """Object ids (a < b)."""
    deviation: float
    """Combined deviation in [0, 1]."""
    confidence: float
    """Relation confidence in [0, 1]."""
    midpoint: np.ndarray
    """(3,) midpoint of the two box centres (m)."""


def explicit_correlation(boxes: dict[int, OBB]) -> tuple[np.ndarray, np.ndarray]:
    """Object ids (K,) and the correlation (K, K) of Eq. 9 on the current boxes (with ER)."""
    ids = np.array(sorted(boxes), dtype=np.int64)
    if len(ids) == 0:
        return ids, np.zeros((0, 0))
    center, rotation, extents = relations.boxes_of([boxes[int(i)] for i in ids])
    return ids, np.asarray(relations.correlation_ground_truth(center, rotation, extents))




def relation_edges(boxes: dict[int, OBB], support: np.ndarray, correlation_ids: np.ndarray,
                   correlation: np.ndarray, config: RelationPointConfig) -> list[RelationEdge]:
    """Every object pair with a support or correlation relation, with deviation and confidence.

    ``support`` (M, 2): (child id, parent id) pairs (parent -1 = floor, skipped); ``correlation``
    (K, K) over ``correlation_ids`` (K,). Ids absent from ``boxes`` are ignored.
    """
    rotations = {i: box.matrix for i, box in boxes.items()}
    yaws = {i: float(np.arctan2(r[1, 0], r[0, 0])) for i, r in rotations.items()}
    support = np.asarray(support, dtype=np.int64).reshape(-1, 2)
    correlation = np.asarray(correlation, dtype=np.float64)
    correlation_ids = np.asarray(correlation_ids, dtype=np.int64)
    if correlation.shape != (len(correlation_ids),) * 2:
        raise ValueError(f"correlation: expected ({len(correlation_ids)}, {len(correlation_ids)}), "
                         f"got {correlation.shape}")
    pairs: dict[tuple[int, int], list[float]] = {}  # (a, b) -> [support conf, support dev, corr conf, corr dev]
    for child, parent in support.tolist():
        if parent < 0 or child == parent or child not in boxes or parent not in boxes:
            continue
        gap = float(relations.support_distance(boxes[parent].center, rotations[parent], boxes[parent].extents,
                                               boxes[child].center, rotations[child], boxes[child].extents))
        entry = pairs.setdefault((min(child, parent), max(child, parent)), [0.0, 0.0, 0.0, 0.0])
        entry[0], entry[1] = 1.0, min(1.0, gap / config.support_scale_m)
    scale = math.radians(config.misalignment_scale_deg)
    for i, j in zip(*np.triu_indices(len(correlation_ids), k=1), strict=True):
        a, b = int(correlation_ids[i]), int(correlation_ids[j])
        confidence = float(max(correlation[i, j], correlation[j, i]))
        if confidence < config.correlation_threshold or a not in boxes or b not in boxes:
            continue
        entry = pairs.setdefault((min(a, b), max(a, b)), [0.0, 0.0, 0.0, 0.0])
        entry[2] = confidence
        entry[3] = min(1.0, float(relations.wall_orientation_error(rotations[a], np.float64(yaws[b]))) / scale)
    return [RelationEdge(a=a, b=b, deviation=min(1.0, support_dev + corr_dev),
                         confidence=1 - (1 - support_conf) * (1 - corr_conf),
                         midpoint=(boxes[a].center + boxes[b].center) / 2)
            for (a, b), (support_conf, support_dev, corr_conf, corr_dev) in sorted(pairs.items())]


def group_relation_edges(edges: list[RelationEdge], config: RelationPointConfig) -> list[list[RelationEdge]]:
    """Groups of relation edges (deviation > threshold), most confident first (paper §5.1)."""
    remaining = sorted((e for e in edges if e.deviation > config.deviation_threshold),
                       key=lambda e: (-e.confidence, -e.deviation, e.a, e.b))
    groups = []
    while remaining:
        group = [remaining[0]]
        members = {remaining[0].a, remaining[0].b}
        for edge in remaining[1:]:
            joined = members | {edge.a, edge.b}
            touches = len(joined) < len(members) + 2
            if touches and len(joined) <= config.max_group_objects:
                group.append(edge)
                members = joined
        groups.append(group)
        remaining = [e for e in remaining if e.a not in members and e.b not in members]
    return groups


def relation_points(groups: list[list[RelationEdge]]) -> np.ndarray:
    """One point (G, 3) per group: the centre of its edges' midpoints."""
    if not groups:
        return np.zeros((0, 3))
    return np.array([np.mean([e.midpoint for e in group], axis=0) for group in groups])
