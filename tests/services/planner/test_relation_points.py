"""Relation interest points: deviating support and correlation edges, grouped (paper §5.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common import relations
from common.obb import OBB
from services.planner.relation_points import (
    RelationEdge,
    RelationPointConfig,
    explicit_correlation,
    group_relation_edges,
    relation_edges,
    relation_points,
)

CONFIG = RelationPointConfig()
TABLE = OBB.from_yaw([1.0, 1.0, 0.375], 0.0, [1.2, 0.8, 0.75])


def _none(ids):
    return np.array(ids, dtype=np.int64), np.zeros((len(ids), len(ids)))


def test_a_floating_lamp_is_a_relation_edge_and_a_resting_one_is_not():
    floating = OBB.from_yaw([1.0, 1.0, 0.75 + 0.08 + 0.2], 0.0, [0.3, 0.3, 0.4])  # 8 cm above the top
    resting = OBB.from_yaw([1.0, 1.0, 0.75 + 0.2], 0.0, [0.3, 0.3, 0.4])
    support = np.array([[2, 1]])
    for lamp, deviation in ((floating, 0.8), (resting, 0.0)):
        edges = relation_edges({1: TABLE, 2: lamp}, support, *_none([1, 2]), CONFIG)
        assert len(edges) == 1 and (edges[0].a, edges[0].b) == (1, 2)
        assert edges[0].deviation == pytest.approx(deviation, abs=1e-9)
        assert edges[0].confidence == 1.0
        assert np.allclose(edges[0].midpoint, (TABLE.center + lamp.center) / 2)
    points = relation_points(group_relation_edges(
        relation_edges({1: TABLE, 2: floating}, support, *_none([1, 2]), CONFIG), CONFIG))
    assert points.shape == (1, 3) and np.allclose(points[0], (TABLE.center + floating.center) / 2)


def test_floor_support_is_no_edge():
    assert relation_edges({1: TABLE}, np.array([[1, -1]]), *_none([1]), CONFIG) == []


def test_correlated_pair_deviates_by_its_misalignment():
    chair = OBB.from_yaw([1.0, 0.2, 0.45], math.radians(30), [0.5, 0.5, 0.9])
    ids = np.array([1, 2])
    correlation = np.array([[1.0, 0.8], [0.8, 1.0]])
    edge, = relation_edges({1: TABLE, 2: chair}, np.zeros((0, 2)), ids, correlation, CONFIG)
    assert edge.deviation == pytest.approx(30 / 45)
    assert edge.confidence == pytest.approx(0.8)
    weakly = relation_edges({1: TABLE, 2: chair}, np.zeros((0, 2)), ids, correlation * 0.5, CONFIG)
    assert weakly == []  # 0.4 < the correlation threshold


def test_support_and_correlation_combine():
    lamp = OBB.from_yaw([1.0, 1.0, 0.75 + 0.03 + 0.2], math.radians(9), [0.3, 0.3, 0.4])
    ids = np.array([1, 2])
    edge, = relation_edges({1: TABLE, 2: lamp}, np.array([[2, 1]]), ids, np.array([[1.0, 0.6], [0.6, 1.0]]), CONFIG)
    assert edge.deviation == pytest.approx(0.3 + 9 / 45)
    assert edge.confidence == pytest.approx(1 - (1 - 1.0) * (1 - 0.6))


def _edge(a, b, confidence):
    return RelationEdge(a=a, b=b, deviation=0.9, confidence=confidence, midpoint=np.array([a + b, 0.0, 0.0]))


def test_groups_are_greedy_by_confidence_with_at_most_four_objects():
    edges = [_edge(1, 2, 0.9), _edge(2, 3, 0.8), _edge(3, 4, 0.7), _edge(4, 5, 0.6), _edge(1, 5, 0.5),
             _edge(6, 7, 0.95), _edge(8, 9, 0.4), RelationEdge(1, 9, deviation=0.4, confidence=1.0, midpoint=np.zeros(3))]
    groups = group_relation_edges(edges, CONFIG)
    # 6-7 first (0.95); then 1-2, joined by 2-3 and 3-4 (4 objects: 4-5 and 1-5 would make 5);
    # then 8-9 (4-5 is gone with object 4); 1-9 deviates only 0.4: no relation edge
    assert [[(e.a, e.b) for e in g] for g in groups] == [[(6, 7)], [(1, 2), (2, 3), (3, 4)], [(8, 9)]]
    points = relation_points(groups)
    assert points[1] == pytest.approx([(3 + 5 + 7) / 3, 0.0, 0.0])


def test_explicit_relations_are_eq9_on_the_current_boxes():
    chair = OBB.from_yaw([1.0, 0.2, 0.45], 0.2, [0.5, 0.5, 0.9])
    ids, correlation = explicit_correlation({5: chair, 2: TABLE})
    assert ids.tolist() == [2, 5]
    center, rotation, extents = relations.boxes_of([TABLE, chair])
    assert np.allclose(correlation, relations.correlation_ground_truth(center, rotation, extents))
    assert explicit_correlation({})[1].shape == (0, 0)


def test_relation_points_mark_what_the_estimate_gets_wrong_not_what_the_optimisation_fixed():
    from common.messages import PlacedObject, Recomposition, Relations
    from services.planner.interest import relation_interest
    from services.planner.methods import OURS

    floating = OBB.from_yaw([1.0, 1.0, 0.75 + 0.15 + 0.2], 0.0, [0.3, 0.3, 0.4])  # the pose expert's lamp: 15 cm up
    resting = OBB.from_yaw([1.0, 1.0, 0.75 + 0.2], 0.0, [0.3, 0.3, 0.4])  # the optimisation put it on the table
    recomposition = Recomposition(
        objects=[PlacedObject(id=1, obb=TABLE, estimate=TABLE), PlacedObject(id=2, obb=resting, estimate=floating)],
        relations=Relations(support=np.array([[2, 1]]), object_ids=np.array([1, 2]), correlation=np.zeros((2, 2))))
    uncertain = relation_interest(recomposition, OURS, RelationPointConfig(boxes="estimate"))
    np.testing.assert_allclose(uncertain, [(TABLE.center + floating.center) / 2])
    assert len(relation_interest(recomposition, OURS, RelationPointConfig(boxes="refined"))) == 0
    recomposition.objects[1].estimate = None  # recorded before v2: the refined boxes stand in
    assert len(relation_interest(recomposition, OURS, RelationPointConfig(boxes="estimate"))) == 0
    with pytest.raises(ValueError, match="relations.boxes"):
        RelationPointConfig(boxes="both")
