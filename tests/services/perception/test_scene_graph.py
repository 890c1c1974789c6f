"""The RGCN's scene graph: node and edge types and values for a hand-made room, and batching."""

from __future__ import annotations

import numpy as np
import pytest

from common.catalog import CATEGORIES
from common.geometry import yaw_matrix
from services.perception.rgcn.scene_graph import (
    EDGE_DIM,
    FLOOR_DIM,
    WALL_DIM,
    SceneGraphConfig,
    build_scene_graph,
    collate,
    room_from_layout,
)

torch = pytest.importorskip("torch")

CONFIG = SceneGraphConfig(feature_dim=8)


@pytest.fixture(scope="module")
def hand_made_room(square_room):
    """``hand_made_room(shift=(0, 0))``: a 4 m square room moved by ``shift`` (metres) holding a table,
    a box overlapping it, and a cabinet 10 cm off the south wall."""

    def room(shift=(0.0, 0.0)):
        centres = np.array([[2.0, 2.0, 0.4], [2.6, 2.0, 0.4], [1.0, 0.4, 0.5]]) + [*shift, 0.0]
        extents = np.array([[1.0, 0.8, 0.8], [0.4, 0.4, 0.8], [1.2, 0.6, 1.0]])
        features = np.arange(24, dtype=np.float32).reshape(3, 8)
        category = np.array([CATEGORIES.index("table"), -1, CATEGORIES.index("cabinet")])
        return square_room(centres, extents, features, category, corner=shift)

    return room


@pytest.fixture(scope="module")
def graph(hand_made_room):
    return build_scene_graph(hand_made_room(), CONFIG)


def test_nodes_have_the_three_types_and_their_features(graph):
    assert graph.object_nodes.shape == (3, CONFIG.object_dim) == (3, 8 + len(CATEGORIES) + 24)
    assert graph.wall_nodes.shape == (4, WALL_DIM) and graph.floor_node.shape == (FLOOR_DIM,)
    np.testing.assert_allclose(graph.origin, [2, 2, 0])  # centre of the floor rectangle, at floor height
    table = graph.object_nodes[0]
    np.testing.assert_array_equal(table[:8], np.arange(8))
    assert table[8 + CATEGORIES.index("table")] == 1 and table[8:8 + len(CATEGORIES)].sum() == 1
    assert graph.object_nodes[1, 8:8 + len(CATEGORIES)].sum() == 0  # unknown category
    corners = table[-24:].reshape(8, 3)
    np.testing.assert_allclose(corners[0], [-0.5, -0.4, 0.0], atol=1e-6)  # (-x, -y, -z) first
    np.testing.assert_allclose(corners[6], [0.5, 0.4, 0.8], atol=1e-6)
    south = graph.wall_nodes[0]  # (0, 0) -> (4, 0)
    np.testing.assert_allclose(south[:3], [0, 1, 0], atol=1e-9)  # inward normal
    np.testing.assert_allclose(south[3:6], [0, -2, 1.25], atol=1e-6)
    np.testing.assert_allclose(south[6:].reshape(4, 3), [[-2, -2, 0], [2, -2, 0], [2, -2, 2.5], [-2, -2, 2.5]], atol=1e-6)
    np.testing.assert_allclose(graph.floor_node[:7], [0, 0, 1, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(graph.floor_node[7:].reshape(4, 3), [[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]])


def test_edges_of_each_type_carry_distance_overlap_and_direction(graph):
    assert graph.oo_edges.shape == (3, 3, EDGE_DIM) and graph.ow_edges.shape == (3, 4, EDGE_DIM)
    assert graph.of_edges.shape == (3, EDGE_DIM)
    table_box = graph.oo_edges[0, 1]
    assert table_box[0] == pytest.approx(0.6)
    np.testing.assert_allclose(table_box[2:], [0.6, 0, 0, 0, 1], atol=1e-6)  # Δ, then aligned headings
    overlap = 0.1 * 0.4 * 0.8  # x 2.4..2.5 of the box inside the table
    assert table_box[1] == pytest.approx(overlap / (0.64 + 0.128 - overlap), rel=1e-4)
    np.testing.assert_allclose(graph.oo_edges[1, 0, :2], table_box[:2])  # symmetric d and r
    assert graph.oo_edges[0, 2, 1] == 0 and graph.oo_edges[0, 0, 1] == 0
    cabinet_south = graph.ow_edges[2, 0]
    assert cabinet_south[0] == pytest.approx(0.4)  # centre 0.4 m from the wall plane
    np.testing.assert_allclose(cabinet_south[2:5], [0, -0.4, 0], atol=1e-6)
    assert cabinet_south[1] == 0  # 10 cm clear of the wall slab
    assert graph.ow_edges[2, 1, 0] == pytest.approx(3.0)  # the east wall (x = 4)
    assert graph.ow_edges[2, 2, 0] == pytest.approx(3.6)  # the north wall (y = 4)
    np.testing.assert_allclose(graph.of_edges[2], [0.5, 0, 0, 0, -0.5, 0, 0], atol=1e-6)  # the floor has no heading


def test_heading_edges_measure_the_turn_from_alignment(hand_made_room):
    room = hand_made_room()
    room.rotation = yaw_matrix(np.radians([0.0, 0.0, 10.0]))  # the cabinet turned 10°
    graph = build_scene_graph(room, CONFIG)
    turn = np.radians(-40.0)  # four times the wall's heading seen from the cabinet
    np.testing.assert_allclose(graph.ow_edges[2, 0, 5:], [np.sin(turn), np.cos(turn)], atol=1e-6)
    np.testing.assert_allclose(graph.ow_edges[2, 1, 5:], [np.sin(turn), np.cos(turn)], atol=1e-6)  # 90° later: same
    np.testing.assert_allclose(graph.oo_edges[2, 0, 5:], [np.sin(turn), np.cos(turn)], atol=1e-6)
    np.testing.assert_allclose(graph.oo_edges[0, 2, 5:], [-np.sin(turn), np.cos(turn)], atol=1e-6)


def test_the_graph_does_not_depend_on_where_the_room_is(graph, hand_made_room):
    moved = build_scene_graph(hand_made_room(shift=(10.0, -3.0)), CONFIG)
    np.testing.assert_allclose(moved.origin, [12, -1, 0])
    for name in ("object_nodes", "wall_nodes", "floor_node", "oo_edges", "ow_edges", "of_edges", "center"):
        np.testing.assert_allclose(getattr(moved, name), getattr(graph, name), atol=1e-4)


def test_collate_pads_graphs_with_masks(graph):
    triangle = np.array([[0, 0], [4, 0], [4, 4]], float)
    small = build_scene_graph(room_from_layout(
        np.array([[1.0, 1.0, 0.3]]), np.eye(3)[None], np.array([[0.5, 0.5, 0.6]]), np.zeros((1, 8), np.float32),
        np.array([0]), triangle, np.roll(triangle, -1, 0), np.full(3, 2.5), triangle, 0.0), CONFIG)
    batch = collate([graph, small])
    assert batch.object_nodes.shape == (2, 3, CONFIG.object_dim) and batch.oo_edges.shape == (2, 3, 3, EDGE_DIM)
    assert batch.object_mask.tolist() == [[True] * 3, [True, False, False]]
    assert batch.wall_mask.tolist() == [[True] * 4, [True, True, True, False]]
    torch.testing.assert_close(batch.rotation[1, 2], torch.eye(3))  # padding stays a valid box
    torch.testing.assert_close(batch.extents[1, 1:], torch.ones(2, 3))
    torch.testing.assert_close(batch.center[0], torch.from_numpy(graph.center))


def test_bad_rooms_are_rejected(hand_made_room):
    room = hand_made_room()
    room.feature = room.feature[:, :4]
    with pytest.raises(ValueError, match=r"feature: expected \(3, 8\)"):
        build_scene_graph(room, CONFIG)
