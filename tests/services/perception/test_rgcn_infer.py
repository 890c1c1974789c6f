"""Serving the RGCN: weights round trip, relate results by request order, fallback without its
features, the check of the catalog its weights were trained on."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from common.messages import Layout, Wall
from common.obb import OBB
from common.rpc_messages import GraphObject, RelateRequest
from common.weights_file import CatalogMismatch
from services.perception.relate_classical import ClassicalRelate, RelateClassicalConfig
from services.perception.rgcn.scene_graph import SceneGraphConfig

torch = pytest.importorskip("torch")

from services.perception.rgcn.infer import (  # noqa: E402
    SHIPPED_RGCN_WEIGHTS,
    FeatureMismatch,
    RGCNRelation,
    RGCNRelator,
    graph_room,
    load_rgcn,
    save_rgcn,
)
from services.perception.rgcn.net import RGCN, RGCNConfig  # noqa: E402

SQUARE = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
ROOM = Layout(floor=SQUARE, walls=[Wall(p0=SQUARE[i], p1=SQUARE[(i + 1) % 4], height=2.5) for i in range(4)])
CONFIG = RGCNConfig(graph=SceneGraphConfig(feature_dim=8), hidden_dim=16, edge_dim=8, rounds=2)


def objects(feature_dim: int = 8) -> list[GraphObject]:
    table = GraphObject(id=10, category="table", obb=OBB.from_yaw([2, 2, 0.35], 0.1, [1.0, 0.8, 0.7], front_known=True),
                        feature=np.ones(feature_dim, np.float32))
    lamp = GraphObject(id=4, category="lamp", obb=OBB.from_yaw([2.1, 2, 0.9], 0, [0.3, 0.3, 0.4]),
                       feature=np.zeros(feature_dim, np.float32))
    return [table, lamp]


@pytest.fixture(scope="module")
def relation():
    torch.manual_seed(0)
    return RGCNRelation(RGCNRelator(RGCN(CONFIG)), ClassicalRelate(RelateClassicalConfig(iterations=5)))


def test_weights_round_trip(tmp_path):
    torch.manual_seed(1)
    network = RGCN(CONFIG)
    save_rgcn(tmp_path / "rgcn.pt", network, {"catalog_hash": "abc"})
    loaded, metadata = load_rgcn(tmp_path / "rgcn.pt")
    assert metadata == {"catalog_hash": "abc"} and loaded.config == CONFIG and not loaded.training
    for name, value in network.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], value)
    assert [p.name for p in tmp_path.iterdir()] == ["rgcn.pt"]  # no temporary file left behind
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not recompose-rgcn"):
        load_rgcn(tmp_path / "other.pt")


def test_an_untrained_network_returns_the_request_boxes_with_relations(relation):
    request = objects()
    result = relation.relate(request, ROOM)
    assert result.implementation == ""
    for given, refined in zip(request, result.obbs, strict=True):
        np.testing.assert_allclose(refined.center, given.obb.center, atol=1e-5)
        np.testing.assert_allclose(refined.extents, given.obb.extents, atol=1e-5)
        assert refined.yaw == pytest.approx(given.obb.yaw, abs=1e-5) and refined.front_known == given.obb.front_known
    assert result.parents.tolist() == [-1, 0]  # the lamp stands on the table
    correlation = result.correlation
    assert correlation.shape == (2, 2) and correlation.dtype == np.float32
    assert correlation[0, 0] == correlation[1, 1] == 1.0 and correlation[0, 1] == pytest.approx(correlation[1, 0])
    assert 0 < correlation[0, 1] < 1


def test_requests_without_the_trained_features_get_the_classical_optimisation(relation):
    assert relation.relate(objects(feature_dim=5), ROOM).implementation == "classical"
    with pytest.raises(FeatureMismatch, match=r"expected \(8,\)"):
        graph_room(objects(feature_dim=0), ROOM, 8)


def test_graph_room_reads_categories_and_layout():
    room = graph_room(objects(), ROOM, 8)
    assert room.category.tolist()[0] >= 0 and room.walls.p0.shape == (4, 2) and room.floor.shape == (4, 2)
    unknown = GraphObject(id=1, category="spaceship", obb=OBB.from_yaw([1, 1, 0.5], 0, [1, 1, 1]),
                          feature=np.zeros(8, np.float32))
    assert graph_room([unknown], Layout(), 8).category.tolist() == [-1]


@pytest.mark.skipif(not SHIPPED_RGCN_WEIGHTS.is_file(), reason="no shipped RGCN weights")
def test_the_worker_serves_the_shipped_network_as_the_learned_preset():
    from services.perception.worker import PerceptionConfig, PerceptionWorker

    worker = PerceptionWorker(PerceptionConfig(device="cpu", torch_threads=1))
    dim = load_rgcn()[0].config.graph.feature_dim
    reply = worker.relate(RelateRequest(objects=objects(dim), layout=ROOM, preset="learned"))
    assert reply.implementation == "learned" and reply.object_ids.tolist() == [10, 4]
    assert reply.correlation.shape == (2, 2) and len(reply.obbs) == 2
    assert worker.relate(RelateRequest(objects=objects(3), layout=ROOM, preset="learned")).implementation == "classical"


def test_the_relate_preset_checks_the_catalog_its_weights_were_trained_on(tiny_catalog, tmp_path, caplog):
    from services.perception.worker import PerceptionConfig

    path = tmp_path / "rgcn.pt"
    save_rgcn(path, RGCN(CONFIG), {"catalog_hash": "0aebb50b06bbd91f"})
    config = PerceptionConfig(catalog_dir=str(tiny_catalog.root))
    with caplog.at_level(logging.WARNING, logger="services.perception"):
        relation = RGCNRelation.from_config(config, "cpu", path)
    assert relation.relator.feature_dim == 8
    (warning,) = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert f"0aebb50b06bbd91f, but the catalog here is {tiny_catalog.hash}" in warning
    with pytest.raises(CatalogMismatch, match=f"0aebb50b06bbd91f, but the catalog here is {tiny_catalog.hash}"):
        RGCNRelation.from_config(dataclasses.replace(config, strict_catalog=True), "cpu", path)
    save_rgcn(path, RGCN(CONFIG), {"catalog_hash": tiny_catalog.hash})
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="services.perception"):
        RGCNRelation.from_config(dataclasses.replace(config, strict_catalog=True), "cpu", path)
    assert caplog.records == []
