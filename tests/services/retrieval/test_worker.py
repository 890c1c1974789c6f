"""The retrieval worker without transport: presets, replies, bad requests, weights of another catalog."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from common.geometry import quat_to_matrix
from common.obb import OBB
from common.rpc_messages import ObjectScan, RetrievalQuery, RetrieveRequest
from common.runtime import BadRequest
from common.weights_file import CatalogMismatch
from services.retrieval.training import export
from services.retrieval.worker import RetrievalConfig, RetrievalWorker, prepare_catalog


def _request(cases, **kwargs) -> RetrieveRequest:
    return RetrieveRequest(queries=[RetrievalQuery(scan=ObjectScan(id=10 + i, points=q.points.astype(np.float32),
                                                                     category_scores=q.category_scores), obb=q.obb)
                                    for i, (q, *_) in enumerate(cases)], **kwargs)


@pytest.fixture(scope="module")
def classical_worker(tiny_catalog, tmp_path_factory):
    return RetrievalWorker(RetrievalConfig(catalog_dir=str(tiny_catalog.root), weights="none",
                                           cache_dir=str(tmp_path_factory.mktemp("cache"))))


@pytest.fixture(scope="module")
def weights_file(small_training, tiny_bank, tmp_path_factory):
    result, config = small_training
    path = tmp_path_factory.mktemp("weights") / "retrieval.pt"
    export(result, config, tiny_bank, path, {"train": ["raycast scans of the tiny catalog"]})
    return path


def test_without_weights_the_worker_serves_classical(classical_worker, complete_scans):
    assert classical_worker.presets == ["classical"] and classical_worker.default == "classical"
    cases = complete_scans(seed=6, prior=True)[:6]
    reply = classical_worker.retrieve(_request(cases))
    assert reply.implementation == "classical"
    assert [o.id for o in reply.objects] == list(range(10, 16))
    for placed, (_, model, _, _) in zip(reply.objects, cases, strict=True):
        assert placed.cad_id == model.id and placed.category == model.category
        assert np.abs(quat_to_matrix(placed.rotation)[:, 2] - [0, 0, 1]).max() < 1e-9
        assert 1 <= len(placed.candidates) <= 4 and 0 < placed.score <= 1
        assert placed.cad_id not in [c.cad_id for c in placed.candidates]
    assert classical_worker.retrieve(RetrieveRequest()).objects == []


def test_a_box_off_its_cloud_does_not_fail_the_other_objects(classical_worker, complete_scans):
    cases = complete_scans(seed=6, prior=True)[:3]
    request = _request(cases)
    off = request.queries[1]
    off.obb = OBB(center=np.asarray(off.obb.center) + [5.0, 0.0, 0.0], rotation=off.obb.rotation,
                  extents=off.obb.extents, front_known=off.obb.front_known)
    reply = classical_worker.retrieve(request)
    assert [o.id for o in reply.objects] == [10, 11, 12]
    for index in (0, 2):
        assert reply.objects[index].cad_id == cases[index][1].id


def test_with_weights_the_default_is_learned_and_every_preset_answers(tiny_catalog, weights_file, complete_scans, tmp_path):
    worker = RetrievalWorker(RetrievalConfig(catalog_dir=str(tiny_catalog.root), weights=str(weights_file),
                                             cache_dir=str(tmp_path), device="cpu"))
    assert worker.presets == ["classical", "learned", "no-geo"] and worker.default == "learned"
    cases = complete_scans(seed=6, prior=True)[:4]
    for preset, expected in (("", "learned"), ("learned", "learned"), ("no-geo", "no-geo"), ("classical", "classical")):
        reply = worker.retrieve(_request(cases, preset=preset))
        assert reply.implementation == expected and len(reply.objects) == 4
    assert "up to date" in prepare_catalog(tiny_catalog, RetrievalConfig(weights=str(weights_file), cache_dir=str(tmp_path)))


def test_bad_requests_are_refused_with_a_reason(classical_worker, tiny_catalog, complete_scans):
    (query, *_), = complete_scans(seed=6, prior=True)[:1]
    good = RetrievalQuery(scan=ObjectScan(id=1, points=query.points.astype(np.float32)), obb=query.obb)

    def refused(request: RetrieveRequest, reason: str) -> None:
        with pytest.raises(BadRequest, match=reason):
            classical_worker.retrieve(request)

    refused(RetrieveRequest(queries=[RetrievalQuery(scan=ObjectScan(id=1, points=np.zeros((0, 3), np.float32)),
                                                    obb=query.obb)]), "empty")
    nan_box = OBB(center=np.array([np.nan, 0, 0]), extents=np.ones(3))
    refused(RetrieveRequest(queries=[RetrievalQuery(scan=good.scan, obb=nan_box)]), "obb.center")
    flat_box = OBB.from_yaw(query.obb.center, 0.0, [1.0, -1.0, 1.0])
    refused(RetrieveRequest(queries=[RetrievalQuery(scan=good.scan, obb=flat_box)]), "positive")
    refused(RetrieveRequest(queries=[good], catalog="0123456789abcdef"), "catalog")
    refused(RetrieveRequest(queries=[good], preset="learned-v9"), "unknown 'learned-v9'")
    refused(RetrieveRequest(queries=[good], preset="learned"), "needs retrieval weights")
    refused(RetrieveRequest(queries=[good, good]), "unique")
    assert classical_worker.retrieve(RetrieveRequest(queries=[good], catalog=tiny_catalog.hash)).objects[0].id == 1


def test_weights_of_another_catalog_warn_with_both_hashes_or_are_refused_when_strict(tiny_catalog, tiny_bank,
                                                                                     small_training, tmp_path, caplog):
    result, config = small_training
    path = tmp_path / "weights" / "retrieval.pt"
    export(result, config, dataclasses.replace(tiny_bank, catalog_hash="0aebb50b06bbd91f"), path, {"train": []})
    settings = {"catalog_dir": str(tiny_catalog.root), "weights": str(path), "cache_dir": str(tmp_path), "device": "cpu"}
    with caplog.at_level(logging.WARNING, logger="services.retrieval"):
        worker = RetrievalWorker(RetrievalConfig(**settings))
    assert worker.default == "learned"
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("0aebb50b06bbd91f" in message and tiny_catalog.hash in message for message in warnings), warnings
    with pytest.raises(CatalogMismatch, match=f"0aebb50b06bbd91f, but the catalog here is {tiny_catalog.hash}"):
        RetrievalWorker(RetrievalConfig(**settings, strict_catalog=True))
