"""What every segmenter returns for one frame, and how it goes on the wire (issue 14).

A segmenter (the trained network, the classical one, a user's exported model) turns one
:class:`common.rpc_messages.SegmentFrame` into :class:`Instances`: a label image at the frame's
resolution and, per label, a distribution over :data:`common.catalog.CATEGORIES` and a score.
:func:`to_frame_masks` writes them as the :class:`common.rpc_messages.FrameMasks` a reply carries.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from common.catalog import CATEGORIES
from common.messages import InstanceLabel
from common.rpc_messages import FrameMasks, SegmentFrame


@dataclass
class Instances:
    """One frame's instances."""

    mask: np.ndarray
    """(H, W) int32, 0 = none, instance i + 1 at its pixels."""
    category_scores: np.ndarray
    """(N, len(CATEGORIES)) float32, each row a distribution (sums to 1)."""
    scores: np.ndarray
    """(N,) float32 confidences in [0, 1]."""

    def __post_init__(self) -> None:
        n = len(self.scores)
        if self.category_scores.shape != (n, len(CATEGORIES)):
            raise ValueError(f"category_scores: expected ({n}, {len(CATEGORIES)}), got {self.category_scores.shape}")
        if self.mask.ndim != 2 or (self.mask.size and not 0 <= self.mask.min() <= self.mask.max() <= n):
            raise ValueError(f"mask: expected (H, W) labels in 0..{n}")

    @classmethod
    def empty(cls, height: int, width: int) -> Instances:
        return cls(mask=np.zeros((height, width), np.int32), category_scores=np.zeros((0, len(CATEGORIES)), np.float32),
                   scores=np.zeros(0, np.float32))


class Segmenter(Protocol):
    """Instance masks of RGB-D frames."""

    def segment(self, frame: SegmentFrame) -> Instances:
        """The frame's instances, at its resolution."""


def to_frame_masks(instances: Instances, min_probability: float = 0.01) -> FrameMasks:
    """The wire form: labels 1..N, each with its most likely category, score and distribution
    (categories below ``min_probability`` left out, the rest renormalised). Labels that cover no
    pixel are dropped."""
    present = set(np.unique(instances.mask).tolist()) - {0}
    labels = []
    for index, (distribution, score) in enumerate(zip(instances.category_scores, instances.scores, strict=True)):
        if index + 1 not in present:
            continue
        kept = {CATEGORIES[c]: float(p) for c, p in enumerate(distribution) if p >= min_probability}
        total = sum(kept.values()) or 1.0
        kept = {category: p / total for category, p in kept.items()}
        best = max(kept, key=kept.get) if kept else CATEGORIES[int(np.argmax(distribution))]
        labels.append(InstanceLabel(label=index + 1, category=best, score=float(np.clip(score, 0.0, 1.0)),
                                    category_scores=kept))
    return FrameMasks(instance_mask=instances.mask.astype(np.int32), instances=labels)
