"""Training samples (services/perception/pose/training/data.py): preparation, symmetry tables, augmentation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.catalog import SYMMETRIES
from common.geometry import matrix_to_quat, yaw_to_quat
from common.obb import OBB
from services.perception.pose.input import PoseInputConfig, footprint_yaw, normalise_scan
from services.perception.pose.training.data import (
    COMPLETE_POINTS,
    augment,
    batch_tensors,
    prepare_shard,
    symmetry_table,
)


def synthetic_shard(box_scan, yaws=(0.3, 2.0), symmetry=("none", "c2")) -> dict[str, np.ndarray]:
    """Arrays in the sim.datasets.pose shard format for boxes standing on the floor."""
    points, complete, centres, extents = [], [], [], []
    for index, angle in enumerate(yaws):
        size = np.array([0.8, 0.5, 0.9]) * (1 + 0.2 * index)
        partial, full = box_scan(size, angle, (index, 1.0), seed=index)
        points.append(partial)
        complete.append(full)
        centres.append([index, 1.0, size[2] / 2])
        extents.append(size)
    padded = np.zeros((len(yaws), 700, 3), np.float32)
    for i, p in enumerate(points):
        padded[i, :len(p)] = p
    return {"points": padded, "n_points": np.array([len(p) for p in points], np.int32),
            "complete": np.array(complete, np.float32), "obb_center": np.array(centres),
            "obb_rotation": yaw_to_quat(np.array(yaws)), "obb_extents": np.array(extents),
            "symmetry": np.array([SYMMETRIES.index(s) for s in symmetry], np.int8),
            "floor_z": np.zeros(len(yaws), np.float32), "category": np.array([0, 1], np.int16)}


def gt_box(samples, index: int) -> OBB:
    return OBB(center=samples.center[index].astype(np.float64), extents=samples.extents[index].astype(np.float64),
               rotation=matrix_to_quat(samples.object_rotation[index].astype(np.float64)))


def test_prepared_samples_map_back_to_the_world(box_scan, tiny_pose_configs):
    shard = synthetic_shard(box_scan)
    samples = prepare_shard(shard, list(SYMMETRIES), tiny_pose_configs[1])
    assert samples.points.shape == (2, 128, 3) and samples.complete.shape == (2, COMPLETE_POINTS, 3)
    world_centre = samples.scan_centre + samples.scale[:, None] * np.einsum("sij,sj->si", samples.scan_frame,
                                                                            samples.center)
    assert np.allclose(world_centre, shard["obb_center"], atol=1e-5)
    # a box's footprint rectangle is the box's: in the local frame it is turned by quarter turns only
    local_yaw = np.arctan2(samples.object_rotation[:, 1, 0], samples.object_rotation[:, 0, 0])
    assert np.allclose(np.remainder(local_yaw + np.pi / 4, np.pi / 2) - np.pi / 4, 0.0, atol=0.05)
    assert np.allclose(samples.extents * samples.scale[:, None], shard["obb_extents"], atol=1e-5)
    assert np.allclose(samples.floor_height, -samples.scan_centre[:, 2] / samples.scale, atol=1e-6)
    assert samples.symmetry.tolist() == [0, 1]
    for i in range(2):
        assert gt_box(samples, i).contains(samples.points[i], margin=1e-4).all()


def test_augmentation_keeps_the_ground_truth_exact(box_scan, tiny_pose_configs):
    samples = prepare_shard(synthetic_shard(box_scan), list(SYMMETRIES), tiny_pose_configs[1])
    turned = augment(samples, np.random.default_rng(0))
    assert not np.allclose(turned.object_rotation, samples.object_rotation)
    for i in range(2):
        box = gt_box(turned, i)
        assert box.contains(turned.points[i], margin=1e-4).all()
        local = np.abs(box.to_local(turned.complete[i]))  # every complete point on the box surface
        assert np.allclose(np.max(local / (box.extents / 2), axis=1), 1.0, atol=1e-4)
    assert np.allclose(np.linalg.norm(turned.points, axis=2).max(axis=1), 1.0, atol=1e-5)
    # Eq. 2's weights: distance to the input over the largest one, the same after augmentation
    for samples_of in (samples, turned):
        for i in range(2):
            to_input = np.linalg.norm(samples_of.complete[i][:, None] - samples_of.points[i][None], axis=2).min(axis=1)
            assert np.allclose(samples.complete_weight[i], to_input / to_input.max(), atol=1e-4)
    assert np.allclose((turned.points.min(1) + turned.points.max(1)) / 2, 0.0, atol=1e-5)
    assert all(abs(footprint_yaw(cloud)) < 1e-4 for cloud in turned.points)  # re-normalised into its own frame
    world = turned.scan_centre[0] + turned.scale[0] * turned.points[0].astype(np.float64) @ turned.scan_frame[0].T
    again = normalise_scan(world, 0.0, PoseInputConfig(n_points=128, n_tokens=32, n_coarse=8))
    def rows(points):
        return points[np.lexsort(np.round(points, 4).T)]

    assert np.allclose(rows(again.points), rows(turned.points[0]), atol=1e-4)  # what inference would make of it
    # the floor stays under the box: the bottom of the GT box is the floor
    bottom = turned.center[:, 2] - turned.extents[:, 2] / 2
    assert np.allclose(bottom, turned.floor_height, atol=1e-5)


def test_symmetry_table_pads_with_repeats():
    yaws, continuous = symmetry_table(np.array([SYMMETRIES.index(s) for s in ("none", "c2", "c4", "inf")]))
    assert np.allclose(yaws[0], 0.0)
    assert np.allclose(yaws[1], [0, math.pi, 0, math.pi])
    assert np.allclose(yaws[2], [0, math.pi / 2, math.pi, 3 * math.pi / 2])
    assert continuous.tolist() == [False, False, False, True]


def test_batch_tensors_give_the_transposed_rotation(box_scan, tiny_pose_configs):
    samples = prepare_shard(synthetic_shard(box_scan), list(SYMMETRIES), tiny_pose_configs[1])
    points, floor, targets = batch_tensors(samples)
    assert points.shape == (2, 128, 3) and floor.shape == (2,)
    assert np.allclose(targets.rotation.numpy(), samples.object_rotation.transpose(0, 2, 1))
    assert targets.symmetry_yaws.shape == (2, 4) and targets.continuous.tolist() == [False, False]


def test_prepare_rejects_unknown_symmetry(box_scan, tiny_pose_configs):
    shard = synthetic_shard(box_scan)
    with pytest.raises(ValueError):
        prepare_shard(shard, ["none", "spiral"], tiny_pose_configs[1])
