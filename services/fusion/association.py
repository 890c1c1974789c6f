"""Instance association: which tracked object each detection of a frame is (paper §3).

The paper maintains object identity across frames "by the KNN method based on the bounding boxes
of objects". Segmenter labels are arbitrary per frame, so identity comes only from
geometry. For every detection the ``neighbours`` nearest objects (by box-centre distance) within
a gate (gap between the two axis-aligned boxes) are candidates; each candidate pair scores

    score = max(contact, box_weight * overlap) * (1 - category_weight + category_weight * p)

where ``contact`` is the fraction of the detection's coarse voxels touching the object's (a
re-observed surface scores near 1, a new face of the same object still touches along its edges),
``overlap`` is the fraction of the detection's (margin-grown) box inside the object's, and ``p``
is the object's normalised vote for the detection's category (a soft cue: segmenters confuse
categories). Detections of one frame are distinct instances, so the assignment is one-to-one:
the Hungarian method maximises the total score over pairs scoring at least ``min_score``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.fusion.voxels import column_bounds, touching_fraction, voxel_downsample


@dataclass
class AssociationConfig:
    """Association of detections to tracked objects (paper §3, KNN on bounding boxes)."""

    voxel_m: float = 0.04
    """Coarse voxel side of the surface-contact cue, metres."""
    neighbours: int = 5
    """K of the KNN: candidate objects per detection, nearest by box centre."""
    gate_m: float = 0.3
    """A detection whose box is farther than this from an object's box never joins it, metres."""
    box_margin_m: float = 0.05
    """Both boxes grow by this on every side before their overlap is measured, metres."""
    box_weight: float = 0.6
    """Weight of the box-overlap cue against the surface-contact cue."""
    category_weight: float = 0.5
    """How strongly category agreement scales the score (0: ignored, 1: disagreement forbids)."""
    min_score: float = 0.25
    """Pairs scoring less are never associated; the detection starts a new object."""


@dataclass
class Footprint:
    """What association compares of a cloud: coarse voxels and axis-aligned box."""

    coarse_keys: np.ndarray
    """Sorted unique voxel keys at :attr:`AssociationConfig.voxel_m`."""
    lower: np.ndarray
    """(3,) box minimum, world metres."""
    upper: np.ndarray
    """(3,) box maximum, world metres."""

    @classmethod
    def of_points(cls, points: np.ndarray, voxel_m: float) -> Footprint:
        """The footprint of a non-empty (N, 3) cloud."""
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"points: expected non-empty (N, 3), got {points.shape}")
        keys, _ = voxel_downsample(points, voxel_m)
        return cls(keys, *column_bounds(points))


def _boxes(footprints: Sequence[Footprint]) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([f.lower for f in footprints]).reshape(-1, 3),
            np.array([f.upper for f in footprints]).reshape(-1, 3))


def box_gaps(lower_a: np.ndarray, upper_a: np.ndarray, lower_b: np.ndarray, upper_b: np.ndarray) -> np.ndarray:
    """Euclidean gaps (A, B) between boxes A (A, 3)+(A, 3) and B (B, 3)+(B, 3); 0 where they overlap."""
    separation = np.maximum(lower_b[None] - upper_a[:, None], lower_a[:, None] - upper_b[None])
    return np.linalg.norm(np.maximum(separation, 0.0), axis=-1)


def box_overlap_fractions(lower_a: np.ndarray, upper_a: np.ndarray, lower_b: np.ndarray, upper_b: np.ndarray,
                          margin_m: float) -> np.ndarray:
    """Fraction (A, B) of each grown box A's volume inside each grown box B."""
    lower_a, upper_a = lower_a - margin_m, upper_a + margin_m
    lower_b, upper_b = lower_b - margin_m, upper_b + margin_m
    sides = np.minimum(upper_a[:, None], upper_b[None]) - np.maximum(lower_a[:, None], lower_b[None])
    inside = np.prod(np.maximum(sides, 0.0), axis=-1)
    return inside / np.prod(upper_a - lower_a, axis=-1)[:, None]


def category_compatibility(category: str, probabilities: Mapping[str, float], weight: float) -> float:
    """The soft category factor ``1 - weight + weight * p(category)``."""
    return 1.0 - weight + weight * float(probabilities.get(category, 0.0))


def distribution_agreement(p: Mapping[str, float], q: Mapping[str, float]) -> float:
    """Bhattacharyya coefficient of two category distributions: 1 when equal, 0 when disjoint."""
    return float(sum(np.sqrt(p[category] * q[category]) for category in p.keys() & q.keys()))


def association_scores(detections: Sequence[Footprint], categories: Sequence[str],
                       objects: Sequence[Footprint], probabilities: Sequence[Mapping[str, float]],
                       config: AssociationConfig) -> np.ndarray:
    """Scores (D, O) of every detection against every object; 0 outside the KNN and the gate."""
    scores = np.zeros((len(detections), len(objects)))
    if not detections or not objects:
        return scores
    det_lower, det_upper = _boxes(detections)
    obj_lower, obj_upper = _boxes(objects)
    centre_distances = np.linalg.norm((det_lower + det_upper)[:, None] / 2 - (obj_lower + obj_upper)[None] / 2,
                                      axis=-1)
    nearest = np.argsort(centre_distances, axis=1, kind="stable")[:, :config.neighbours]
    gaps = box_gaps(det_lower, det_upper, obj_lower, obj_upper)
    overlaps = box_overlap_fractions(det_lower, det_upper, obj_lower, obj_upper, config.box_margin_m)
    for d, candidates in enumerate(nearest):
        for o in candidates[gaps[d, candidates] <= config.gate_m]:
            contact = touching_fraction(detections[d].coarse_keys, objects[o].coarse_keys)
            geometry = max(contact, config.box_weight * min(overlaps[d, o], 1.0))
            scores[d, o] = geometry * category_compatibility(categories[d], probabilities[o],
                                                             config.category_weight)
    return scores


def assign(scores: np.ndarray, min_score: float) -> np.ndarray:
    """One-to-one assignment (D,) of detections to objects maximising the total score; -1 = none.

    Pairs below ``min_score`` are never assigned.
    """
    if scores.ndim != 2:
        raise ValueError(f"scores: expected (D, O), got {scores.shape}")
    assignment = np.full(scores.shape[0], -1, dtype=np.int64)
    if scores.size == 0:
        return assignment
    allowed = scores >= min_score
    rows, cols = linear_sum_assignment(np.where(allowed, -scores, 0.0))
    keep = allowed[rows, cols]
    assignment[rows[keep]] = cols[keep]
    return assignment
