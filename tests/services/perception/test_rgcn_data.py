"""RGCN samples from scene-graph shards: the dataset format, noise, turning, features, held-out inputs."""

from __future__ import annotations

import numpy as np
import pytest

from common.catalog import CATEGORIES, SYMMETRIES
from common.geometry import yaw_to_quat
from common.obb import CORNER_SIGNS
from sim.datasets.scene import BoxNoiseConfig, pack_graphs
from sim.datasets.shards import build_sharded

pytest.importorskip("torch")

from services.perception.rgcn.scene_graph import SceneGraphConfig  # noqa: E402
from services.perception.rgcn.training.data import (  # noqa: E402
    SampleConfig,
    held_out_sample,
    load_scene_records,
    training_sample,
)
from services.perception.rgcn.training.losses import SceneLossConfig  # noqa: E402

GRAPH, LOSS = SceneGraphConfig(), SceneLossConfig()
ROOM = np.array([[0, 0], [5, 0], [5, 4], [0, 4]], float)


def graph_sample(seed: int) -> dict:
    """A scene-graph sample as :func:`sim.datasets.scene.scan_graph` writes it: 3 boxes, their face clouds."""
    rng = np.random.default_rng(seed)
    centres = np.array([[1.5, 2.0, 0.4], [3.5, 0.35, 0.5], [3.5, 0.35, 1.15]])
    extents = np.array([[1.0, 0.8, 0.8], [1.2, 0.7, 1.0], [0.3, 0.3, 0.3]])
    rotations = yaw_to_quat(np.array([0.1, 0.0, 0.0]))
    points = np.zeros((3, 64, 3), np.float32)
    for i in range(3):
        local = rng.uniform(-0.5, 0.5, (64, 3)) * extents[i]
        local[:, 0] = extents[i, 0] / 2 * CORNER_SIGNS[i % 2, 0]  # one visible face
        points[i] = local + centres[i]
    n_points = np.array([64, 64, 0], np.int32)
    points[2] = 0
    noisy = centres + rng.normal(0, 0.1, (3, 3))
    return {"room_seed": seed, "wall_height": 2.5, "gt_center": centres, "gt_rotation": rotations,
            "gt_extents": extents, "noisy_center": noisy, "noisy_rotation": rotations, "noisy_extents": extents * 1.1,
            "category": np.array([CATEGORIES.index(c) for c in ("table", "cabinet", "lamp")], np.int16),
            "seg_category": np.array([CATEGORIES.index("desk"), CATEGORIES.index("cabinet"), -1], np.int16),
            "cad_id": np.array(["table_000", "cabinet_000", "lamp_000"], "<U32"),
            "symmetry": np.array([SYMMETRIES.index(s) for s in ("c2", "none", "inf")], np.int8),
            "parent": np.array([-1, -1, 1], np.int32), "points": points, "n_points": n_points,
            "wall_p0": ROOM, "wall_p1": np.roll(ROOM, -1, axis=0), "floor": ROOM}


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    tables = {"categories": list(CATEGORIES), "symmetries": list(SYMMETRIES)}
    build_sharded(root, "scene", 3, {"seed": 0, "split": "train", "shard_size": 2, "catalog_hash": "x", "config": {}},
                  tables, lambda index, size, rng, advance: pack_graphs([graph_sample(index * 2 + k) for k in range(size)]))
    return load_scene_records(root)[0]


def test_records_read_the_shards_with_the_segmenters_categories(records):
    assert len(records) == 3 and records[0].n_objects == 3
    record = records[0]
    assert record.category.tolist() == [CATEGORIES.index("desk"), CATEGORIES.index("cabinet"), -1]  # never seen
    assert record.symmetry == ["c2", "none", "inf"]
    assert [len(p) for p in record.points] == [64, 64, 0] and record.wall_height == pytest.approx(2.5)


def test_a_noise_free_turned_sample_has_its_ground_truth_as_input(records):
    config = SampleConfig(noise=BoxNoiseConfig(translation_std_m=0.0, yaw_std_deg=0.0, scale_std=0.0))
    turned = training_sample(records[0], np.random.default_rng(3), config, GRAPH, LOSS)
    np.testing.assert_allclose(turned.graph.center, turned.targets.center, atol=1e-5)
    np.testing.assert_allclose(turned.graph.rotation, turned.targets.rotation, atol=1e-6)
    straight = training_sample(records[0], np.random.default_rng(3),
                               SampleConfig(noise=config.noise, turn_rooms=False), GRAPH, LOSS)
    assert not np.allclose(turned.graph.center, straight.graph.center, atol=1e-3)  # the room turned ...
    distances = [np.linalg.norm(s.graph.center[:, None] - s.graph.center[None], axis=-1) for s in (turned, straight)]
    np.testing.assert_allclose(distances[0], distances[1], atol=1e-5)  # ... rigidly
    np.testing.assert_allclose(turned.graph.object_nodes[:, :512], straight.graph.object_nodes[:, :512])
    assert turned.graph.object_nodes[0, :512].sum() > 0 and turned.graph.object_nodes[2, :512].sum() == 0
    assert turned.targets.parents.tolist() == [-1, -1, 1]


def test_training_noise_is_fresh_and_held_out_inputs_are_the_stored_boxes(records):
    rng = np.random.default_rng(0)
    first, second = (training_sample(records[1], rng, SampleConfig(), GRAPH, LOSS) for _ in range(2))
    assert not np.allclose(first.graph.extents, second.graph.extents)
    held = held_out_sample(records[1], SampleConfig(), GRAPH, LOSS)
    np.testing.assert_allclose(held.graph.center + held.graph.origin, records[1].noisy_center, atol=1e-5)
    np.testing.assert_allclose(held.graph.extents, records[1].noisy_extents, atol=1e-6)
    np.testing.assert_allclose(held.targets.center + held.graph.origin, records[1].gt_center, atol=1e-9)
