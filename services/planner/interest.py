"""The interest points of one planning step (paper §5.1): frontier, object and relation points.

Frontier points come from the occupancy grid; object points compare each object's scan with its
placed CAD model; relation points come from the recomposition's support pairs and correlations
(or, for the explicit-relations ablation, Eq. 9 on the current boxes). The method's switches
(paper §6.5: w/o OP, w/o RP, w/o Opt) turn the last two off.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from common.messages import Recomposition, SceneState
from services.planner.decision import InterestPoints
from services.planner.frontiers import Frontier, FrontierConfig, frontier_points
from services.planner.methods import Method
from services.planner.object_points import ObjectPointConfig, object_points
from services.planner.relation_points import (
    RelationPointConfig,
    explicit_correlation,
    group_relation_edges,
    relation_edges,
    relation_points,
)


@dataclass
class InterestConfig:
    """All three kinds of interest points."""

    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    objects: ObjectPointConfig = field(default_factory=ObjectPointConfig)
    relations: RelationPointConfig = field(default_factory=RelationPointConfig)


def relation_interest(recomposition: Recomposition, method: Method, config: RelationPointConfig) -> np.ndarray:
    """Relation points (R, 3) of a recomposition, on the boxes ``config.boxes`` names (the refined
    ones where a recomposition carries no estimate: one recorded before v2)."""
    boxes = {placed.id: placed.estimate if config.boxes == "estimate" and placed.estimate is not None
             else placed.obb for placed in recomposition.objects}
    if method.explicit_relations:
        ids, correlation = explicit_correlation(boxes)
    else:
        ids, correlation = recomposition.relations.object_ids, recomposition.relations.correlation
    edges = relation_edges(boxes, recomposition.relations.support, ids, correlation, config)
    return relation_points(group_relation_edges(edges, config))


def scene_interest(state: SceneState, recomposition: Recomposition, frontiers: list[Frontier], method: Method,
                   config: InterestConfig, surface_samples: Callable[[str], np.ndarray | None] | None,
                   object_cache: dict | None = None) -> InterestPoints:
    """Interest points of the scene after ``state``; ``surface_samples(cad_id)`` gives canonical
    catalog surface points (needed only when the method has object points); ``object_cache``
    keeps object points of unchanged objects between calls."""
    interest = InterestPoints(frontier=frontier_points(frontiers, state.layout.floor_z))
    if method.object_points:
        if surface_samples is None:
            raise ValueError("object points need the catalog's surface samples")
        scans = {obj.id: np.asarray(obj.points, dtype=np.float64) for obj in state.objects}
        interest.objects = object_points(scans, recomposition.objects, surface_samples, config.objects, object_cache)
    if method.relation_points and method.relate:
        interest.relations = relation_interest(recomposition, method, config.relations)
    return interest
