"""Serving the pose network (services/perception/pose/infer.py) and its presets, and the check of
the catalog its weights were trained on."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest
import torch

from common.geometry import yaw_matrix
from common.obb import OBB
from common.rpc_messages import ObjectScan, PoseRequest
from common.weights_file import CatalogMismatch
from services.perception import presets
from services.perception.classical_pose import occupancy_descriptor
from services.perception.pose import infer as pose_infer
from services.perception.pose.infer import LearnedPose, obb_from_prediction, read_weights, save_weights
from services.perception.pose.input import NormalisedScan
from services.perception.pose.net import PoseNet
from services.perception.worker import PerceptionConfig, PerceptionWorker


def test_obb_is_the_aabb_rotated_back_and_unnormalised():
    scan = NormalisedScan(points=np.zeros((1, 3), np.float32), centre=np.array([1.0, 2.0, 0.5]), frame=np.eye(3),
                          scale=2.0, floor_height=-0.25)
    rotation = yaw_matrix(-math.pi / 2)  # R maps the local frame into the canonical one: the object is turned +90°
    box = obb_from_prediction(rotation, np.array([0.1, 0.0, 0.0]), np.array([0.5, 0.25, 0.4]), scan)
    assert box.front_known
    assert np.allclose(box.center, [1.0, 2.2, 0.5])  # R^T (0.1, 0, 0) = (0, 0.1, 0), times 2
    assert np.allclose(box.extents, [1.0, 0.5, 0.8])
    expected = OBB.from_yaw([1.0, 2.2, 0.5], math.pi / 2, [1.0, 0.5, 0.8])
    assert np.allclose(box.corners(), expected.corners())  # the fixed corner order of common.obb
    # a local frame turned by 0.3 rad about z turns the box with it
    scan.frame = yaw_matrix(0.3)
    turned = obb_from_prediction(rotation, np.array([0.1, 0.0, 0.0]), np.array([0.5, 0.25, 0.4]), scan)
    offset = 0.2 * np.array([math.cos(0.3 + math.pi / 2), math.sin(0.3 + math.pi / 2), 0.0])
    assert np.allclose(turned.corners(), OBB.from_yaw([1.0, 2.0, 0.5] + offset, 0.3 + math.pi / 2,
                                                      [1.0, 0.5, 0.8]).corners())


@pytest.fixture
def weights_file(tmp_path, tiny_pose_configs):
    torch.manual_seed(0)
    net_config, input_config = tiny_pose_configs
    path = tmp_path / "pose.pt"
    save_weights(path, PoseNet(net_config), input_config, "cafe", {"steps": 0})
    return path


def scans(box_scan) -> list[ObjectScan]:
    return [ObjectScan(id=7 + i, points=box_scan([0.6, 0.4, 0.8], 0.5 * i, (i, 0.0), seed=i)[0].astype(np.float32))
            for i in range(3)]


def test_weights_round_trip(weights_file, tiny_pose_configs):
    payload = read_weights(weights_file)
    assert payload["catalog_hash"] == "cafe" and payload["record"] == {"steps": 0}
    estimator = LearnedPose.load(weights_file)
    assert estimator.model.config == tiny_pose_configs[0]
    assert not estimator.model.training


def test_inference_is_deterministic_and_keeps_ids(weights_file, box_scan):
    estimator = LearnedPose.load(weights_file)
    first, second = estimator.estimate(scans(box_scan), 0.0), estimator.estimate(scans(box_scan), 0.0)
    assert [r.id for r in first] == [7, 8, 9]
    for a, b in zip(first, second, strict=True):
        assert np.array_equal(a.obb.center, b.obb.center) and np.array_equal(a.obb.rotation, b.obb.rotation)
        assert np.array_equal(a.obb.extents, b.obb.extents) and np.array_equal(a.feature, b.feature)
        assert a.obb.front_known and a.feature.shape == (32,)
        assert abs(a.obb.matrix[2, 2] - 1) < 1e-6  # gravity-aligned heading


def test_a_batch_split_answers_the_same(weights_file, box_scan):
    whole = LearnedPose.load(weights_file).estimate(scans(box_scan), 0.0)
    split = LearnedPose(LearnedPose.load(weights_file).model, LearnedPose.load(weights_file).input_config,
                        max_batch=2).estimate(scans(box_scan), 0.0)
    for a, b in zip(whole, split, strict=True):
        assert np.allclose(a.obb.center, b.obb.center, atol=1e-5)


def test_read_weights_rejects_other_files(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"format": "something"}, path)
    with pytest.raises(ValueError, match="recompose-pose-weights"):
        read_weights(path)


def test_learned_preset_answers_over_the_worker(weights_file, box_scan, monkeypatch, tmp_path):
    worker = PerceptionWorker(PerceptionConfig(device="cpu", torch_threads=1))
    monkeypatch.setitem(presets.LEARNED_WEIGHTS, "pose", tmp_path / "absent.pt")
    assert worker.pose(PoseRequest(objects=scans(box_scan))).implementation == "classical"
    monkeypatch.setitem(presets.LEARNED_WEIGHTS, "pose", weights_file)
    monkeypatch.setattr(pose_infer, "SHIPPED_POSE_WEIGHTS", weights_file)
    for requested in ("", "learned"):
        reply = worker.pose(PoseRequest(objects=scans(box_scan), preset=requested))
        assert reply.implementation == "learned"
        assert [r.id for r in reply.results] == [7, 8, 9]
        assert all(r.obb.front_known for r in reply.results)
        # the feature relate consumes: the occupancy descriptor of the cloud in the network's box
        for result, scan in zip(reply.results, scans(box_scan), strict=True):
            descriptor = occupancy_descriptor(np.asarray(scan.points, np.float64), result.obb)
            assert descriptor.sum() > 0
            np.testing.assert_array_equal(result.feature, descriptor)


def test_no_pose_weight_preset_needs_its_own_weights(weights_file, box_scan, monkeypatch, tmp_path):
    worker = PerceptionWorker(PerceptionConfig(device="cpu", torch_threads=1))
    monkeypatch.setattr(presets, "PLAIN_CHAMFER_WEIGHTS", tmp_path / "absent.pt")
    from common.runtime import BadRequest

    with pytest.raises(BadRequest, match="not available"):
        worker.pose(PoseRequest(objects=scans(box_scan), preset="no-pose-weight"))


def test_the_learned_preset_checks_the_catalog_its_weights_were_trained_on(weights_file, tiny_pose_configs,
                                                                           tiny_catalog, box_scan, monkeypatch,
                                                                           tmp_path, caplog):
    config = PerceptionConfig(device="cpu", torch_threads=1, catalog_dir=str(tiny_catalog.root))
    strict = dataclasses.replace(config, strict_catalog=True)
    with caplog.at_level(logging.WARNING, logger="services.perception"):
        LearnedPose.from_config(config, "cpu", weights_file)  # trained on catalog "cafe"
    (warning,) = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert f"trained on catalog cafe, but the catalog here is {tiny_catalog.hash}" in warning
    with pytest.raises(CatalogMismatch, match=f"cafe, but the catalog here is {tiny_catalog.hash}"):
        LearnedPose.from_config(strict, "cpu", weights_file)
    with pytest.raises(CatalogMismatch, match="no catalog here"):
        LearnedPose.from_config(dataclasses.replace(strict, catalog_dir=str(tmp_path / "none")), "cpu", weights_file)
    matching = tmp_path / "matching.pt"
    save_weights(matching, PoseNet(tiny_pose_configs[0]), tiny_pose_configs[1], tiny_catalog.hash, {"steps": 0})
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="services.perception"):
        assert LearnedPose.from_config(strict, "cpu", matching).catalog_hash == tiny_catalog.hash
    assert caplog.records == []
    # a strict worker refuses the learned preset's requests, naming the reason
    monkeypatch.setitem(presets.LEARNED_WEIGHTS, "pose", weights_file)
    monkeypatch.setattr(pose_infer, "SHIPPED_POSE_WEIGHTS", weights_file)
    with pytest.raises(CatalogMismatch, match="strict_catalog"):
        PerceptionWorker(strict).pose(PoseRequest(objects=scans(box_scan), preset="learned"))
