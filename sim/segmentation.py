"""The simulated instance segmenter: ground-truth ids through an error model (docs/architecture.md).

The paper segments frames with Mask R-CNN (paper §3); a perfect mask from the renderer would make
category accuracy trivially 1, so in simulation the ground-truth instance image goes through the
error model below, whose defaults are fixed by issue 3 and change only with a stated reason:

- an object is missed when fewer than 300 of its pixels are visible, or less than 15 % of the
  area it would cover without occluders (the renderer counts that area by raycasting the object
  alone: :meth:`sim.render.RaycastRenderer.unoccluded_pixel_counts`);
- each detection's mask is eroded by 2 px (``cv2.erode``, 5x5 square), as segmenters lose
  boundary pixels; one left empty is dropped;
- 10 % of detections of a category with confusable partners (:data:`CONFUSABLE`)
  take one of those partners' names instead;
- every detection gets a confidence score, lower on average for confused ones;
- labels are fresh random positive integers every frame, listed in random order, so no
  ground-truth identity or order leaks out.

The output is what :class:`common.messages.RGBDFrame` carries: an (H, W) int32 label image,
0 = nothing, and one :class:`common.messages.InstanceLabel` per label present.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from common.catalog import CATEGORIES
from common.messages import InstanceLabel

_CONFUSABLE_GROUPS: tuple[tuple[str, ...], ...] = (
    ("chair", "sofa"), ("table", "desk"), ("cabinet", "nightstand", "bookshelf"), ("display", "lamp"),
)

CONFUSABLE: dict[str, tuple[str, ...]] = {
    category: tuple(other for group in _CONFUSABLE_GROUPS if category in group for other in group if other != category)
    for category in CATEGORIES
}
"""Categories the simulated segmenter may mistake each category for (symmetric; empty where none).
The error model's own table: nothing outside the simulator may know it (issue 14)."""

MAX_LABEL = 2**31 - 1
"""Labels are drawn from 1..MAX_LABEL - 1 (int32, positive)."""


@dataclass(frozen=True)
class SegmentationErrorConfig:
    """The error model's parameters; the defaults are issue 3's, documented there and above."""

    enabled: bool = True
    """False: every visible object is detected with its true category, score 1, no erosion
    (labels are still reshuffled)."""
    min_visible_px: int = 300
    """Objects with fewer visible pixels are missed, pixels (at the configured resolution)."""
    min_visible_fraction: float = 0.15
    """Objects showing less of the area they would cover without occluders are missed."""
    erosion_px: int = 2
    """Mask erosion radius, pixels (a (2r + 1)-square structuring element)."""
    confusion_rate: float = 0.10
    """Probability that a detection of a confusable category is named as one of its partners."""
    score_range: tuple[float, float] = (0.70, 1.00)
    """Scores of correctly named detections are uniform in this range."""
    confused_score_range: tuple[float, float] = (0.40, 0.80)
    """Scores of confused detections are uniform in this range (segmenters doubt their errors)."""

    def __post_init__(self) -> None:
        if self.min_visible_px < 0 or self.erosion_px < 0:
            raise ValueError("segmentation: pixel thresholds must be >= 0")
        if not (0 <= self.min_visible_fraction <= 1 and 0 <= self.confusion_rate <= 1):
            raise ValueError("segmentation: fractions and rates must lie in [0, 1]")
        for low, high in (self.score_range, self.confused_score_range):
            if not 0 <= low <= high <= 1:
                raise ValueError(f"segmentation: score range must satisfy 0 <= low <= high <= 1, got {low}, {high}")


@dataclass
class Segmentation:
    """One frame's simulated segmenter output."""

    instance_mask: np.ndarray
    """(H, W) int32 labels, 0 = nothing; labels are arbitrary per frame."""
    labels: list[InstanceLabel]
    """Category and score of every label in ``instance_mask``."""
    detected_instances: dict[int, int]
    """Label -> ground-truth instance id (for tests and training data; never published)."""


def visible_pixel_counts(instance_ids: np.ndarray, n_instances: int) -> np.ndarray:
    """Visible pixels per instance id 0..n_instances, (n_instances + 1,)."""
    if instance_ids.ndim != 2:
        raise ValueError(f"instance_ids: expected (H, W), got {instance_ids.shape}")
    return np.bincount(instance_ids.ravel(), minlength=n_instances + 1)[:n_instances + 1]


def erode_instances(instance_ids: np.ndarray, radius_px: int) -> np.ndarray:
    """Each instance's mask eroded by ``radius_px`` (a pixel keeps its id only when its whole
    (2r + 1)-square neighbourhood carries the same id); the image border does not erode."""
    if instance_ids.ndim != 2:
        raise ValueError(f"instance_ids: expected (H, W), got {instance_ids.shape}")
    if radius_px == 0:
        return instance_ids.copy()
    if instance_ids.min() < 0 or instance_ids.max() > np.iinfo(np.uint16).max:
        raise ValueError(f"instance_ids: expected values in 0..65535, got {instance_ids.min()}..{instance_ids.max()}")
    kernel = np.ones((2 * radius_px + 1, 2 * radius_px + 1), np.uint8)
    ids16 = instance_ids.astype(np.uint16)
    uniform = cv2.erode(ids16, kernel) == cv2.dilate(ids16, kernel)
    return np.where(uniform, instance_ids, 0).astype(instance_ids.dtype)


def draw_labels(count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` distinct random labels in 1..MAX_LABEL - 1."""
    labels = np.unique(rng.integers(1, MAX_LABEL, size=count))
    while len(labels) < count:
        labels = np.unique(np.concatenate([labels, rng.integers(1, MAX_LABEL, size=count - len(labels))]))
    return rng.permutation(labels)


def simulate_segmentation(instance_ids: np.ndarray, categories: Sequence[str],
                          unoccluded_px: Mapping[int, int], confusable: Mapping[str, Sequence[str]],
                          config: SegmentationErrorConfig, rng: np.random.Generator) -> Segmentation:
    """Run the error model on a ground-truth instance image.

    ``instance_ids``: (H, W) int, 0 = no object. ``categories[i]``: category of instance i
    (index 0 unused). ``unoccluded_px[i]``: pixels instance i would cover alone, needed for every
    instance with at least ``min_visible_px`` visible pixels. ``confusable``: category -> the
    categories it may be mistaken for.
    """
    instance_ids = np.asarray(instance_ids)
    visible = visible_pixel_counts(instance_ids, len(categories) - 1)
    present = [i for i in np.flatnonzero(visible) if i > 0]
    if config.enabled:
        detected = [i for i in present if visible[i] >= config.min_visible_px
                    and visible[i] >= config.min_visible_fraction * max(unoccluded_px[i], 1)]
        eroded = erode_instances(instance_ids, config.erosion_px)
        remaining = visible_pixel_counts(eroded, len(categories) - 1)
        detected = [i for i in detected if remaining[i] > 0]
    else:
        detected, eroded = present, instance_ids
    labels = draw_labels(len(detected), rng)
    label_of = np.zeros(len(categories), dtype=np.int32)
    records, detected_instances = [], {}
    for label, instance_id in zip(labels.tolist(), detected, strict=True):
        label_of[instance_id] = label
        category, score = categories[instance_id], 1.0
        if config.enabled:
            partners = tuple(confusable.get(category, ()))
            confused = bool(partners) and rng.random() < config.confusion_rate
            if confused:
                category = str(partners[rng.integers(len(partners))])
            score = float(rng.uniform(*(config.confused_score_range if confused else config.score_range)))
        records.append(InstanceLabel(label=label, category=category, score=score))
        detected_instances[label] = int(instance_id)
    records = [records[i] for i in rng.permutation(len(records))]
    return Segmentation(instance_mask=label_of[eroded], labels=records, detected_instances=detected_instances)
