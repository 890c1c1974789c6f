"""Held-out figures of a segmenter on rendered frames: mask AP50 and mIoU, per category.

Mask AP50 (PASCAL VOC style, all-point interpolated precision-recall area): per category, the
predictions named that category (their most likely one) are taken by falling score; each is a
true positive when it overlaps an unmatched ground-truth instance of the category with mask IoU
>= 0.5. Ground-truth instances smaller than ``min_gt_px`` are not asked for: a prediction that
matches no counted instance but has most of its pixels on such a small one counts neither way.
The class-agnostic AP50 ignores categories. mIoU is the semantic IoU (every pixel's class:
background or the category of the instance covering it) per category, over all frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from common.catalog import CATEGORIES
from services.segmentation.instances import Instances
from services.segmentation.training.data import Frames

MIN_GT_PX_FRACTION = 300 / (640 * 480)
"""Smallest ground-truth instance counted, as a share of the image (the simulator's 300 px at 640x480)."""


@dataclass
class _Prediction:
    frame: int
    category: int
    score: float
    mask: np.ndarray


def average_precision(hits: list[tuple[float, bool]], n_truth: int) -> float:
    """All-point interpolated AP of (score, is true positive) pairs against ``n_truth`` instances."""
    if n_truth == 0:
        return float("nan")
    if not hits:
        return 0.0
    order = sorted(hits, key=lambda hit: -hit[0])
    true_positive = np.cumsum([hit for _, hit in order])
    precision = true_positive / np.arange(1, len(order) + 1)
    recall = true_positive / n_truth
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float(np.sum(steps * envelope))


def _match(predictions: list[_Prediction], truths: dict[int, list[np.ndarray]], small: dict[int, np.ndarray],
           ) -> tuple[list[tuple[float, bool]], int]:
    """(score, hit) pairs and the truth count of one category's predictions across frames."""
    used = {frame: np.zeros(len(masks), bool) for frame, masks in truths.items()}
    hits = []
    for prediction in sorted(predictions, key=lambda p: -p.score):
        masks = truths.get(prediction.frame, [])
        best, best_iou = -1, 0.5
        for index, mask in enumerate(masks):
            if used[prediction.frame][index]:
                continue
            union = np.count_nonzero(mask | prediction.mask)
            iou = np.count_nonzero(mask & prediction.mask) / union if union else 0.0
            if iou >= best_iou:
                best, best_iou = index, iou
        if best >= 0:
            used[prediction.frame][best] = True
            hits.append((prediction.score, True))
        elif np.count_nonzero(prediction.mask & small.get(prediction.frame, False)) * 2 <= np.count_nonzero(prediction.mask):
            hits.append((prediction.score, False))
    return hits, sum(len(masks) for masks in truths.values())


def evaluate_segmenter(frames: Frames, segment: Callable[[int], Instances]) -> dict[str, float]:
    """The figures (module docstring) of ``segment(index) -> Instances`` over ``frames``.

    Keys: ``ap50``, ``ap50_agnostic``, ``miou``, and ``ap50_<category>``, ``iou_<category>`` for
    each category present.
    """
    n_categories = len(CATEGORIES)
    predictions: dict[int, list[_Prediction]] = {c: [] for c in range(n_categories)}
    agnostic: list[_Prediction] = []
    truths: dict[int, dict[int, list[np.ndarray]]] = {c: {} for c in range(n_categories)}
    agnostic_truths: dict[int, list[np.ndarray]] = {}
    small: dict[int, np.ndarray] = {}
    intersection = np.zeros(n_categories + 1)
    union = np.zeros(n_categories + 1)
    for index in range(len(frames)):
        instance = frames.instance[index]
        min_px = MIN_GT_PX_FRACTION * instance.size
        small[index] = np.zeros(instance.shape, bool)
        for number in np.unique(instance):
            if number == 0:
                continue
            mask = instance == number
            if np.count_nonzero(mask) < min_px:
                small[index] |= mask
                continue
            category = int(frames.instance_category[index][number - 1])
            truths[category].setdefault(index, []).append(mask)
            agnostic_truths.setdefault(index, []).append(mask)
        result = segment(index)
        predicted_semantic = np.zeros(instance.shape, np.int64)
        for label, (distribution, score) in enumerate(zip(result.category_scores, result.scores, strict=True), 1):
            mask = result.mask == label
            if not mask.any():
                continue
            category = int(np.argmax(distribution))
            predicted_semantic[mask] = category + 1
            predictions[category].append(_Prediction(index, category, float(score), mask))
            agnostic.append(_Prediction(index, -1, float(score), mask))
        truth_semantic = frames.semantic(index)
        for cls in range(1, n_categories + 1):
            truth, predicted = truth_semantic == cls, predicted_semantic == cls
            intersection[cls] += np.count_nonzero(truth & predicted)
            union[cls] += np.count_nonzero(truth | predicted)
    figures: dict[str, float] = {}
    aps, ious = [], []
    for c, category in enumerate(CATEGORIES):
        if not truths[c] and union[c + 1] == 0:
            continue
        if truths[c]:
            figures[f"ap50_{category}"] = average_precision(*_match(predictions[c], truths[c], small))
            aps.append(figures[f"ap50_{category}"])
        if union[c + 1] > 0:
            figures[f"iou_{category}"] = float(intersection[c + 1] / union[c + 1])
            ious.append(figures[f"iou_{category}"])
    figures["ap50"] = float(np.mean(aps)) if aps else 0.0
    figures["miou"] = float(np.mean(ious)) if ious else 0.0
    figures["ap50_agnostic"] = average_precision(*_match(agnostic, agnostic_truths, small))
    return figures
