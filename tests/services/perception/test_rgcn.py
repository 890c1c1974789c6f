"""The RGCN: identity at zero residual, residual box refinement, permutation equivariance, masks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import yaw_matrix
from services.perception.rgcn.scene_graph import (
    SceneGraphConfig,
    build_scene_graph,
    collate,
    room_from_layout,
)

torch = pytest.importorskip("torch")

from services.perception.rgcn.net import RGCN, RGCNConfig, parameter_count, refine_boxes  # noqa: E402

GRAPH = SceneGraphConfig(feature_dim=16)
FLOOR = np.array([[0, 0], [6, 0], [6, 5], [3, 5], [3, 7], [0, 7]], float)


def random_room(count: int, seed: int = 0, order: np.ndarray | None = None):
    rng = np.random.default_rng(seed)
    centres = np.c_[rng.uniform(0.5, 5.5, count), rng.uniform(0.5, 4.5, count), rng.uniform(0.2, 1.0, count)]
    rotations = yaw_matrix(rng.uniform(-math.pi, math.pi, count))
    extents = rng.uniform(0.3, 1.2, (count, 3))
    features = rng.normal(size=(count, 16)).astype(np.float32)
    category = rng.integers(0, 14, count)
    order = np.arange(count) if order is None else order
    return room_from_layout(centres[order], rotations[order], extents[order], features[order], category[order], FLOOR,
                            np.roll(FLOOR, -1, 0), np.full(len(FLOOR), 2.6), FLOOR, 0.0)


def network(seed: int = 0, zero_head: bool = True) -> RGCN:
    torch.manual_seed(seed)
    net = RGCN(RGCNConfig(graph=GRAPH, hidden_dim=32, edge_dim=8, rounds=2)).eval()
    if not zero_head:
        with torch.no_grad():
            net.pose_head[-1].weight.normal_(0, 0.05)
    return net


def test_an_untrained_network_returns_its_input_boxes():
    batch = collate([build_scene_graph(random_room(7), GRAPH)])
    with torch.no_grad():
        out = network()(batch)
    torch.testing.assert_close(out.center, batch.center)
    torch.testing.assert_close(out.rotation, batch.rotation)
    torch.testing.assert_close(out.extents, batch.extents)


def test_residuals_move_turn_and_scale_a_box_about_its_centre():
    center, rotation, extents = torch.tensor([[1.0, 2.0, 0.5]]), torch.eye(3)[None], torch.tensor([[2.0, 1.0, 1.0]])
    residual = torch.tensor([[0.1, -0.2, 0.0, math.pi / 2, math.log(2.0), 0.0, 0.0]])
    moved, turned, scaled = refine_boxes(center, rotation, extents, residual)
    torch.testing.assert_close(moved, torch.tensor([[1.1, 1.8, 0.5]]))
    torch.testing.assert_close(turned[0] @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]))
    torch.testing.assert_close(scaled, torch.tensor([[4.0, 1.0, 1.0]]))
    with pytest.raises(ValueError, match=r"expected \(1, 7\)"):
        refine_boxes(center, rotation, extents, residual[:, :6])


def test_message_passing_is_permutation_equivariant_over_objects():
    order = np.random.default_rng(5).permutation(9)
    net = network(zero_head=False)
    with torch.no_grad():
        out = net(collate([build_scene_graph(random_room(9), GRAPH)]))
        permuted = net(collate([build_scene_graph(random_room(9, order=order), GRAPH)]))
    assert out.center.sub(collate([build_scene_graph(random_room(9), GRAPH)]).center).abs().max() > 1e-3
    index = torch.from_numpy(order)
    torch.testing.assert_close(permuted.center[0], out.center[0, index], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(permuted.extents[0], out.extents[0, index], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(permuted.correlation_logit[0], out.correlation_logit[0][index][:, index],
                               atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out.correlation_logit[0], out.correlation_logit[0].T)  # symmetric pairs


def test_padding_does_not_change_a_graph_and_batched_equals_single():
    net = network(zero_head=False)
    small, large = build_scene_graph(random_room(3, seed=1), GRAPH), build_scene_graph(random_room(8, seed=2), GRAPH)
    with torch.no_grad():
        alone = net(collate([small]))
        together = net(collate([small, large]))
    torch.testing.assert_close(together.center[0, :3], alone.center[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(together.correlation_logit[0, :3, :3], alone.correlation_logit[0], atol=1e-5, rtol=1e-5)


def test_config_round_trips_and_sizes_the_object_encoder():
    config = RGCNConfig(graph=GRAPH, hidden_dim=32, edge_dim=8, rounds=2)
    assert RGCNConfig.from_json(config.to_json()) == config
    net = RGCN(config)
    assert net.object_encoder[0].in_features == GRAPH.object_dim and len(net.rounds) == 2
    assert parameter_count(net) == sum(p.numel() for p in net.parameters())
    room = random_room(2)
    room.feature = room.feature[:, :4]
    wrong = collate([build_scene_graph(room, SceneGraphConfig(feature_dim=4))])
    with pytest.raises(ValueError, match="object_nodes"):
        net(wrong)
