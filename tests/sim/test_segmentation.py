"""Tests of sim/segmentation.py: misses, erosion, confusions, scores and label reshuffling."""

from __future__ import annotations

import numpy as np
import pytest

from common.catalog import CATEGORIES
from sim.segmentation import (
    CONFUSABLE,
    MAX_LABEL,
    SegmentationErrorConfig,
    draw_labels,
    erode_instances,
    simulate_segmentation,
)

CONFIG = SegmentationErrorConfig()
NO_CONFUSION: dict[str, tuple[str, ...]] = {}


def _squares(*squares: tuple[int, int, int, int], shape=(200, 200)) -> np.ndarray:
    """An instance image with instance i + 1 filling rows r0:r1, columns c0:c1 of ``squares[i]``."""
    ids = np.zeros(shape, dtype=np.int32)
    for index, (r0, r1, c0, c1) in enumerate(squares):
        ids[r0:r1, c0:c1] = index + 1
    return ids


def _segment(ids, categories, unoccluded, confusable=NO_CONFUSION, config=CONFIG, seed=0):
    return simulate_segmentation(ids, categories, unoccluded, confusable, config, np.random.default_rng(seed))


def test_objects_below_300_visible_pixels_are_missed():
    ids = _squares((10, 20, 10, 20), (50, 70, 50, 70))  # 100 px and 400 px
    result = _segment(ids, ["", "lamp", "chair"], {1: 100, 2: 400})
    assert [label.category for label in result.labels] == ["chair"]
    assert list(result.detected_instances.values()) == [2]


def test_objects_showing_less_than_15_percent_are_missed():
    ids = _squares((10, 30, 10, 30), (50, 70, 50, 70))  # 400 px each
    result = _segment(ids, ["", "sofa", "bed"], {1: 4000, 2: 2000})  # 10 % and 20 % visible
    assert [label.category for label in result.labels] == ["bed"]


def test_masks_are_eroded_by_two_pixels():
    ids = _squares((40, 80, 40, 80), (40, 80, 80, 120))  # two touching 40 x 40 squares
    result = _segment(ids, ["", "desk", "chair"], {1: 1600, 2: 1600})
    by_instance = {instance: label for label, instance in result.detected_instances.items()}
    for instance, (c0, c1) in [(1, (42, 78)), (2, (82, 118))]:
        rows, cols = np.nonzero(result.instance_mask == by_instance[instance])
        assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (42, 78, c0, c1)
        assert len(rows) == 36 * 36


def test_erosion_keeps_the_image_border():
    ids = _squares((0, 30, 0, 30))
    eroded = erode_instances(ids, 2)
    assert np.array_equal(eroded[:28, :28], ids[:28, :28])
    assert not eroded[28:].any() and not eroded[:, 28:].any()


def test_labels_are_reshuffled_every_frame():
    ids = _squares((10, 40, 10, 40), (60, 90, 60, 90), (120, 150, 10, 40))
    categories, unoccluded = ["", "table", "chair", "lamp"], {1: 900, 2: 900, 3: 900}
    rng = np.random.default_rng(0)
    frames = [simulate_segmentation(ids, categories, unoccluded, NO_CONFUSION, CONFIG, rng) for _ in range(5)]
    label_sets = [frozenset(label.label for label in frame.labels) for frame in frames]
    assert len(set(label_sets)) == 5
    for frame in frames:
        labels = [label.label for label in frame.labels]
        assert len(set(labels)) == 3 and all(0 < label < MAX_LABEL for label in labels)
        assert set(np.unique(frame.instance_mask)) == {0, *labels}
        assert frame.instance_mask.dtype == np.int32
        for label, instance in frame.detected_instances.items():
            assert np.all(ids[frame.instance_mask == label] == instance)


def test_confusions_happen_in_ten_percent_of_confusable_detections():
    ids = _squares((0, 40, 0, 40), (0, 40, 60, 100), (60, 100, 0, 40), (60, 100, 60, 100), (120, 160, 0, 40))
    categories = ["", "chair", "chair", "table", "table", "lamp"]
    confusable = {"chair": ("sofa",), "table": ("desk",)}
    rng = np.random.default_rng(42)
    confused = total = 0
    for _ in range(400):
        result = simulate_segmentation(ids, categories, {i: 1600 for i in range(1, 6)}, confusable, CONFIG, rng)
        for label in result.labels:
            truth = categories[result.detected_instances[label.label]]
            if truth == "lamp":
                assert label.category == "lamp"
                continue
            total += 1
            if label.category != truth:
                assert label.category == confusable[truth][0]
                assert 0.4 <= label.score <= 0.8
                confused += 1
            else:
                assert 0.7 <= label.score <= 1.0
    assert total == 1600
    assert confused / total == pytest.approx(0.10, abs=0.025)


def test_disabled_model_passes_ground_truth_through():
    ids = _squares((10, 15, 10, 15))
    result = _segment(ids, ["", "chair"], {1: 25}, {"chair": ("sofa",)},
                      SegmentationErrorConfig(enabled=False))
    assert len(result.labels) == 1 and result.labels[0].category == "chair" and result.labels[0].score == 1.0
    assert np.count_nonzero(result.instance_mask) == 25


def test_draw_labels_are_distinct_and_positive():
    labels = draw_labels(50, np.random.default_rng(3))
    assert len(set(labels.tolist())) == 50 and labels.min() >= 1 and labels.max() < MAX_LABEL


def test_config_rejects_bad_rates():
    with pytest.raises(ValueError, match="fractions and rates"):
        SegmentationErrorConfig(confusion_rate=1.5)


def test_confusable_is_symmetric_and_matches_the_error_model():
    assert set(CONFUSABLE) == set(CATEGORIES)
    for category, others in CONFUSABLE.items():
        assert category not in others
        for other in others:
            assert category in CONFUSABLE[other]
    assert CONFUSABLE["chair"] == ("sofa",)
    assert CONFUSABLE["table"] == ("desk",)
    assert set(CONFUSABLE["nightstand"]) == {"cabinet", "bookshelf"}
    assert CONFUSABLE["lamp"] == ("display",)
    assert CONFUSABLE["toilet"] == ()


def test_the_label_list_does_not_follow_ground_truth_order():
    """Labels come in random order, so a consumer cannot read instance ids off the list's order."""
    ids = _squares(*[(10 + 30 * i, 35 + 30 * i, 10, 40) for i in range(6)])
    categories = ["", "chair", "table", "bed", "lamp", "plant", "toilet"]
    orders = set()
    for seed in range(20):
        result = simulate_segmentation(ids, categories, {i: 10_000 for i in range(1, 7)}, NO_CONFUSION,
                                       SegmentationErrorConfig(enabled=False), np.random.default_rng(seed))
        orders.add(tuple(result.detected_instances[label.label] for label in result.labels))
    assert len(orders) > 10
