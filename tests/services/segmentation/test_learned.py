"""The shipped segmentation network on rendered frames it never saw (test-split rooms and models)."""

from __future__ import annotations

import numpy as np
import pytest

from common.catalog import CATEGORIES
from common.rpc_messages import SegmentFrame
from services.segmentation.learned import SHIPPED_WEIGHTS, HeadsSegmenter, load_weights
from sim.noise import apply_depth_noise, depth_to_uint16

LARGE_FRACTION = 0.02
"""Objects covering at least this share of the image are "large"."""


@pytest.fixture(scope="module")
def segmenter() -> HeadsSegmenter:
    return HeadsSegmenter.from_weights(SHIPPED_WEIGHTS)


def _views(seed: int, count: int):
    """``count`` (frame, ground-truth ids, categories) of a test-split room, each looking at an object."""
    from sim.catalog import open_catalog
    from sim.datasets.views import ScanConfig, ScanRoom, sample_viewpoint
    from sim.rooms import generate_room

    catalog = open_catalog(None)
    rng = np.random.default_rng(seed)
    spec = generate_room(seed, catalog, split="test")
    config = ScanConfig()
    with ScanRoom(spec, catalog, config, rng) as room:
        views = []
        while len(views) < count:
            target = np.asarray(spec.objects[int(rng.integers(len(spec.objects)))].translation)
            pose = sample_viewpoint(room, target, rng)
            if pose is None:
                continue
            view = room.renderer.render(pose, with_color=True)
            depth = depth_to_uint16(apply_depth_noise(view.depth_m, config.noise, rng), 0.001)
            frame = SegmentFrame(K=config.camera.K, T_world_cam=pose, color=view.color, depth=depth, depth_scale=0.001)
            views.append((frame, view.instance_ids, room.world.categories))
    return views


def test_the_weights_record_what_they_were_trained_on():
    network, metadata = load_weights(SHIPPED_WEIGHTS)
    record = metadata["record"]
    assert record["dataset_parameters"]["split"] == "train" and record["held_out_parameters"]["split"] == "test"
    assert (network.config.width, network.config.height) == tuple(record["input_size"]) == (160, 120)
    assert record["held_out_metrics"]["ap50"] >= 0.5


def test_masks_of_large_objects_overlap_the_truth(segmenter):
    """On full-size 640 x 480 frames of unseen rooms, most large objects get a mask with IoU >= 0.7."""
    ious, right_category = [], []
    for frame, truth, categories in _views(2_000_017, 3) + _views(2_000_029, 3):
        instances = segmenter.segment(frame)
        assert instances.mask.shape == truth.shape
        for instance_id in np.unique(truth):
            mask = truth == instance_id
            if instance_id == 0 or mask.mean() < LARGE_FRACTION:
                continue
            overlaps = [(np.count_nonzero(mask & (instances.mask == label)) /
                         np.count_nonzero(mask | (instances.mask == label)), label)
                        for label in range(1, len(instances.scores) + 1)]
            best, label = max(overlaps, default=(0.0, 0))
            ious.append(best)
            if label:
                right_category.append(CATEGORIES[int(np.argmax(instances.category_scores[label - 1]))]
                                      == categories[instance_id])
    # Measured with the shipped weights: 10 of these 13 large objects reach IoU 0.7, median 0.92; the
    # other three (0.59-0.65) lose a part to a neighbour or to the background.
    assert len(ious) >= 8
    assert np.mean(np.array(ious) >= 0.7) >= 0.7, f"IoUs of large objects: {np.round(ious, 2).tolist()}"
    assert np.median(ious) >= 0.85 and min(ious) >= 0.5
    assert np.mean(right_category) >= 0.7
