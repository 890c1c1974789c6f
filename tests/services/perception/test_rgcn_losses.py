"""The RGCN loss: Eq. 4 terms and the corner term against hand-computed values, gradients, batching."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import yaw_matrix
from services.perception.rgcn.scene_graph import SceneGraphConfig, build_scene_graph, collate

torch = pytest.importorskip("torch")

from services.perception.rgcn.net import RGCNOutput  # noqa: E402
from services.perception.rgcn.training.losses import (  # noqa: E402
    SceneLossConfig,
    graph_loss_terms,
    scene_loss,
    scene_targets,
)

GRAPH = SceneGraphConfig(feature_dim=4)
LOSS = SceneLossConfig()
# A table on the floor, a lamp on the table, a cabinet against the south wall: no overlap, all supported.
GT_CENTRES = np.array([[2.0, 2.0, 0.4], [2.0, 2.0, 1.0], [1.0, 0.3, 0.5]])
GT_EXTENTS = np.array([[1.0, 0.8, 0.8], [0.3, 0.3, 0.4], [1.2, 0.6, 1.0]])


@pytest.fixture(scope="module")
def targets(square_room):
    room = square_room(GT_CENTRES, GT_EXTENTS, np.zeros((3, 4), np.float32), np.zeros(3, np.int64))
    graph = build_scene_graph(room, GRAPH)
    return graph, scene_targets(room, graph, GRAPH, LOSS)


def terms_of(targets, centres=GT_CENTRES, yaws=(0.0, 0.0, 0.0), extents=GT_EXTENTS, logits=None):
    graph, target = targets
    centre = torch.tensor(np.asarray(centres, float) - graph.origin, requires_grad=True)
    rotation = torch.tensor(yaw_matrix(np.asarray(yaws)))
    logits = torch.zeros(3, 3, dtype=torch.float64) if logits is None else logits
    return centre, graph_loss_terms(centre, rotation, torch.tensor(np.asarray(extents, float)), logits, target, LOSS)


def test_targets_hold_the_ground_truth_relations(targets):
    _, target = targets
    assert target.parents.tolist() == [-1, 0, -1]  # the lamp stands on the table
    assert target.wall_adjacent[:, 0].tolist() == [False, False, True]  # cabinet by the south wall
    assert target.correlation[0, 1] == pytest.approx(math.exp(-0.2 * 0.6), rel=1e-6)  # supported: SD 0, TE 0.6 m
    assert target.correlation[0, 2] == pytest.approx(math.exp(-0.6 - 0.2 * math.hypot(1.0, 1.7, 0.1)), rel=1e-6)


def test_the_relation_terms_vanish_at_the_ground_truth(targets):
    _, terms = terms_of(targets)
    for name in ("overlap", "support", "wall", "corner"):
        assert float(terms[name].detach()) == pytest.approx(0.0, abs=1e-6), name


def test_levitation_overlap_and_misalignment_cost_what_they_should(targets):
    lifted = GT_CENTRES + [[0, 0, 0.1], [0, 0, 0], [0, 0, 0]]  # the table levitates 10 cm, the lamp sinks into it
    terms = {k: v.detach() for k, v in terms_of(targets, centres=lifted)[1].items()}
    assert float(terms["support"]) == pytest.approx((0.1 + 0.1 + 0.1) / 3, abs=1e-6)  # lamp: its 10 cm + the table's
    assert float(terms["corner"]) == pytest.approx(0.1 / 3 / 3, abs=1e-6)  # one box, z of every corner, 10 cm
    _, terms = terms_of(targets, yaws=(0.0, 0.0, math.radians(10)))
    assert terms["wall"].item() == pytest.approx(math.radians(10) / 3, abs=1e-6)
    pushed = GT_CENTRES + [[0, 0, 0], [0, 0, 0], [0, -0.04, 0]]  # 4 cm into the 5 cm south wall slab
    centre, terms = terms_of(targets, centres=pushed)
    assert terms["overlap"].item() == pytest.approx((0.04 / 0.6) / 3, rel=1e-3)  # that share of the cabinet's volume
    terms["overlap"].backward()
    assert centre.grad[2, 1] < 0  # descending the overlap moves the cabinet back into the room (+y)


def test_correlation_cross_entropy_is_lowest_at_the_target_logits(targets):
    _, target = targets
    exact = torch.logit(torch.tensor(target.correlation).clamp(1e-6, 1 - 1e-6))
    _, best = terms_of(targets, logits=exact)
    _, worse = terms_of(targets, logits=exact + 1.0)
    assert float(best["correlation"]) < float(worse["correlation"])


def test_the_batch_loss_weighs_the_terms_as_eq_4(targets):
    graph, target = targets
    batch = collate([graph, graph])
    lifted = batch.center.clone()
    lifted[:, 0, 2] += 0.1
    output = RGCNOutput(center=lifted, rotation=batch.rotation, extents=batch.extents,
                        correlation_logit=torch.zeros(2, 3, 3))
    total, means = scene_loss(output, batch, [target, target], LOSS)
    expected = (LOSS.overlap_weight * means["overlap"] + LOSS.support_weight * means["support"]
                + LOSS.wall_weight * means["wall"] + LOSS.correlation_weight * means["correlation"]
                + LOSS.corner_weight * means["corner"])
    assert float(total) == pytest.approx(expected, rel=1e-5)
    assert means["support"] == pytest.approx(0.3 / 3, abs=1e-5)
