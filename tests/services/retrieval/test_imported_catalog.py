"""Retrieval over an imported catalog whose categories the shipped networks never saw: by shape, with a warning."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh
from primitive_meshes import write_primitives

from common.geometry import yaw_matrix
from common.obb import OBB
from services.retrieval.presets import PRESETS
from services.retrieval.retriever import ScanQuery
from services.retrieval.weights import SHIPPED_WEIGHTS
from services.retrieval.worker import RetrievalConfig, load_resources
from sim.catalog.imported import import_catalog

SEGMENTER_VOTES = {"chair": 0.7, "table": 0.3}
"""What the segmenter might say of a crate or a barrel: it only knows its own 14 categories."""


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("imported_retrieval")
    return import_catalog(folder / "meshes", write_primitives(folder), folder / "catalog", progress=False)


def _query(catalog, model, votes, seed):
    rng = np.random.default_rng(seed)
    yaw, centre = rng.uniform(-np.pi, np.pi), np.array([1.0, -2.0, 0.6])
    points = catalog.surface_points(model.id, 3000, seed=5) @ yaw_matrix(yaw).T + centre
    return ScanQuery(points, OBB.from_yaw(centre, yaw, model.extents), votes)


@pytest.mark.parametrize("preset", ["classical", "learned"])
def test_every_imported_model_is_found_by_shape_whatever_the_votes(imported, preset, tmp_path, caplog):
    if preset == "learned" and not SHIPPED_WEIGHTS.is_file():
        pytest.skip("no shipped retrieval weights")
    config = RetrievalConfig(catalog_dir=str(imported.root), cache_dir=str(tmp_path / "cache"),
                             weights="" if preset == "learned" else "none")
    with caplog.at_level(logging.WARNING, logger="services.retrieval"):
        catalog, resources = load_resources(config)
    assert any("crate, barrel, ball, cone, ring are not among the 14" in r.getMessage() for r in caplog.records)
    retriever = PRESETS[preset].build(resources)
    for seed, model in enumerate(catalog.models):
        (found,) = retriever.retrieve([_query(catalog, model, SEGMENTER_VOTES, seed)])
        assert (found.cad_id, found.category) == (model.id, model.category), preset


def test_in_a_mixed_catalog_the_votes_outrank_an_unknown_category(tmp_path):
    """The documented limit: a vote for a category the catalog holds keeps the classical retriever to
    that category's models, so a model of a category the segmenter cannot name is not searched."""
    write_primitives(tmp_path)
    trimesh.creation.box(extents=(0.8, 0.5, 1.2)).export(tmp_path / "meshes" / "cabinet_01.obj")
    (tmp_path / "mixed.csv").write_text("model_id,category\ncabinet_01,cabinet\nball_01,ball\n")
    catalog = import_catalog(tmp_path / "meshes", tmp_path / "mixed.csv", tmp_path / "catalog", progress=False)
    _, resources = load_resources(RetrievalConfig(catalog_dir=str(catalog.root), weights="none"))
    retriever = PRESETS["classical"].build(resources)
    ball = catalog.get("ball_01")
    (voted,) = retriever.retrieve([_query(catalog, ball, {"cabinet": 0.9, "chair": 0.1}, 0)])
    (unvoted,) = retriever.retrieve([_query(catalog, ball, {}, 0)])
    assert voted.cad_id == "cabinet_01" and unvoted.cad_id == "ball_01"
