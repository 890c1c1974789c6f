"""Classical segmenter: ray-cast boxes on a floor before a wall, a rendered simulator room, edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.catalog import CATEGORIES
from common.geometry import camera_pose
from common.rpc_messages import SegmentFrame
from services.segmentation.classical import (
    ClassicalSegmenter,
    ClassicalSegmenterConfig,
    category_distribution,
)
from sim.camera import CameraConfig

CAMERA = CameraConfig().resized(160, 120)
POSE = camera_pose(np.array([0.0, 0.0, 1.3]), yaw=0.0, pitch=math.radians(20.0))
"""1.3 m above the floor at the origin, looking along +x, tilted 20 degrees down."""


def ray_cast(boxes: list[tuple[np.ndarray, np.ndarray]], wall_x: float | None, floor_z: float = 0.0,
             pose: np.ndarray = POSE, camera: CameraConfig = CAMERA) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m along the optical axis) and ids (0 = floor / wall, i + 1 = box i) of axis-aligned boxes
    ``(low, high)`` standing in a world with a floor at ``floor_z`` and a wall at x = ``wall_x``."""
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones(u.shape)], axis=-1)
    directions = rays @ pose[:3, :3].T
    centre = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(directions[..., 2] < 0, (floor_z - centre[2]) / directions[..., 2], np.inf)
        if wall_x is not None:
            depth = np.minimum(depth, np.where(directions[..., 0] > 0, (wall_x - centre[0]) / directions[..., 0], np.inf))
        ids = np.zeros(depth.shape, np.int32)
        for index, (low, high) in enumerate(boxes):
            first, second = (low - centre) / directions, (high - centre) / directions
            enter = np.nanmax(np.minimum(first, second), axis=-1)
            leave = np.nanmin(np.maximum(first, second), axis=-1)
            hit = (leave >= enter) & (enter > 0) & (enter < depth)
            depth[hit], ids[hit] = enter[hit], index + 1
    return np.where(np.isfinite(depth), depth, 0.0), ids


def frame_of(depth_m: np.ndarray, pose: np.ndarray = POSE, K: np.ndarray = CAMERA.K) -> SegmentFrame:
    """A SegmentFrame with ``depth_m`` in millimetres and a grey image."""
    return SegmentFrame(K=K, T_world_cam=pose, color=np.full((*depth_m.shape, 3), 128, np.uint8),
                        depth=np.round(depth_m * 1000.0).astype(np.uint16))


def iou(first: np.ndarray, second: np.ndarray) -> float:
    return float((first & second).sum() / (first | second).sum())


def best_iou(truth: np.ndarray, mask: np.ndarray) -> float:
    """Best IoU of the ``truth`` pixels with any predicted label of ``mask``."""
    return max((iou(truth, mask == label) for label in range(1, int(mask.max()) + 1)), default=0.0)


@pytest.mark.parametrize("camera", [CAMERA, CameraConfig()], ids=["160x120", "640x480"])
def test_a_box_on_the_floor_before_a_wall_is_one_instance_and_the_layout_is_unlabelled(camera):
    box = (np.array([2.0, -0.4, 0.0]), np.array([2.5, 0.4, 0.8]))
    depth, ids = ray_cast([box], wall_x=4.0, camera=camera)
    assert (ids == 1).mean() > 0.04
    instances = ClassicalSegmenter().segment(frame_of(depth, K=camera.K))
    assert instances.mask.shape == depth.shape
    assert instances.mask.max() == 1
    assert iou(instances.mask == 1, ids == 1) >= 0.9
    assert not instances.mask[ids == 0].any()


def test_two_overlapping_boxes_at_different_depths_are_split_by_the_depth_discontinuity():
    near = (np.array([1.8, -0.6, 0.0]), np.array([2.2, 0.1, 0.6]))
    far = (np.array([3.0, -0.2, 0.0]), np.array([3.4, 0.6, 1.2]))
    depth, ids = ray_cast([near, far], wall_x=4.5)
    columns_of = [set(np.flatnonzero((ids == k).any(axis=0))) for k in (1, 2)]
    assert columns_of[0] & columns_of[1], "the boxes must overlap in the image"
    instances = ClassicalSegmenter().segment(frame_of(depth))
    assert instances.mask.max() == 2
    assert best_iou(ids == 1, instances.mask) >= 0.9
    assert best_iou(ids == 2, instances.mask) >= 0.9


def test_the_floor_need_not_be_at_z_zero():
    raised = camera_pose(np.array([0.0, 0.0, 1.8]), yaw=0.0, pitch=math.radians(20.0))
    box = (np.array([2.0, -0.4, 0.5]), np.array([2.5, 0.4, 1.3]))
    depth, ids = ray_cast([box], wall_x=4.0, floor_z=0.5, pose=raised)
    instances = ClassicalSegmenter().segment(frame_of(depth, raised))
    assert instances.mask.max() == 1
    assert iou(instances.mask == 1, ids == 1) >= 0.9


def test_large_objects_of_a_rendered_room_are_found():
    """Room 1_000_003 (train split) from the robot's start pose at 160x120, noiseless raycast depth.

    Measured: the two objects over 800 px, a bookshelf (1752 px) and a cabinet (3185 px), come out
    with IoU 0.97 and 0.98; the smaller chair, plant and lamp at 0.94, 0.99 and 0.69; no floor or
    wall pixel is labelled. Over 24 views (start pose and three headings) of six train rooms
    1_000_003 .. 1_000_021, 25 of 35 objects over 800 px reach IoU >= 0.5 (mean best IoU 0.69): the
    misses are furniture fronts that pass for walls, walls kept as objects at room corners, and
    objects flush with their neighbours, which merge.
    """
    from sim.catalog import open_catalog
    from sim.rooms import generate_room
    from sim.simulator import SimConfig, Simulator

    catalog = open_catalog(None)
    spec = generate_room(1_000_003, catalog, split="train")
    with Simulator(spec, catalog, SimConfig(renderer="raycast", camera=CAMERA)) as sim:
        view = sim.render_view(sim.camera_pose)
        frame = frame_of(view.depth_m, sim.camera_pose, sim.K)
    instances = ClassicalSegmenter().segment(frame)
    truth_ids, counts = np.unique(view.instance_ids[view.instance_ids > 0], return_counts=True)
    large = truth_ids[counts >= 800]
    assert len(large) == 2
    for truth in large:
        assert best_iou(view.instance_ids == truth, instances.mask) >= 0.9
    assert not instances.mask[view.instance_ids == 0].any()


def test_invalid_depth_gives_no_instances():
    frame = frame_of(np.zeros((CAMERA.height, CAMERA.width)))
    instances = ClassicalSegmenter().segment(frame)
    assert instances.mask.shape == (CAMERA.height, CAMERA.width)
    assert instances.mask.max() == 0 and len(instances.scores) == 0


def test_a_floor_alone_gives_no_instances():
    depth, _ = ray_cast([], wall_x=None)
    assert (depth > 0).mean() > 0.5
    instances = ClassicalSegmenter().segment(frame_of(depth))
    assert instances.mask.max() == 0


def test_a_wall_alone_gives_no_instances():
    depth, _ = ray_cast([], wall_x=3.0)
    instances = ClassicalSegmenter().segment(frame_of(depth))
    assert instances.mask.max() == 0


def test_the_size_prior_tells_a_bookshelf_from_a_bed():
    config = ClassicalSegmenterConfig()
    bookshelf = category_distribution(np.array([1.8, 0.9, 0.3]), False, config)
    bed = category_distribution(np.array([0.6, 2.0, 1.5]), False, config)
    shelf, bed_index = CATEGORIES.index("bookshelf"), CATEGORIES.index("bed")
    assert bookshelf[shelf] > bookshelf[bed_index]
    assert bed[bed_index] > bed[shelf]
    assert CATEGORIES[int(np.argmax(bookshelf))] == "bookshelf"
    assert CATEGORIES[int(np.argmax(bed))] == "bed"
    for distribution in (bookshelf, bed):
        assert distribution.sum() == pytest.approx(1.0, abs=1e-6)
        assert distribution.min() >= config.category_floor / len(CATEGORIES) - 1e-7


def test_instances_carry_distributions_and_scores_in_range():
    level = camera_pose(np.array([0.0, 0.0, 1.3]), yaw=0.0, pitch=math.radians(5.0))
    shelf = (np.array([2.0, -0.45, 0.0]), np.array([2.3, 0.45, 1.8]))
    depth, _ = ray_cast([shelf], wall_x=4.0, pose=level)
    instances = ClassicalSegmenter().segment(frame_of(depth, level))
    assert instances.mask.max() == 1
    assert instances.category_scores.sum(axis=1) == pytest.approx(np.ones(1), abs=1e-6)
    assert 0.0 <= instances.scores[0] <= 1.0
    distribution = instances.category_scores[0]
    assert distribution[CATEGORIES.index("bookshelf")] > distribution[CATEGORIES.index("bed")]
