"""The Scan2CAD benchmark's alignment accuracy (Avetisyan et al. 2019, §6; docs/scan2cad.md).

A predicted model counts as aligned to a ground-truth model when their categories match and its
translation error is at most 20 cm, its rotation error at most 20° and its scale error at most 20 %.
As in the benchmark's ``Routines/Script/EvaluateBenchmark.py``, predictions are taken in their
order, each is matched to the first ground-truth model of its category, in ground-truth order, that
is not matched yet and that it aligns to, and each ground-truth model is matched at most once.
Accuracy is then reported per ground-truth instance (aligned / all) and per class (the mean over
the ground truth's categories of each category's accuracy).

Errors, both sides in one world frame (ours: z up; placements as docs/conventions.md):

- translation: the distance between the models' bounding-box centres (the benchmark compares the
  CAD frames' origins, which for its ShapeNet models sit off the box centre by ``center``; both
  agree when the rotations and scales agree);
- rotation: the angle of R_predᵀ·R_gt, minimised over the ground-truth model's symmetries about its
  up axis (half turns, quarter turns, or 36 samples of the full turn for a body of revolution, as
  the benchmark samples ``__SYM_ROTATE_UP_INF``);
- scale: |mean(e_pred / e_gt) − 1| over the three axes, where e are the placed extents (a model's
  canonical extents times its scale). With the same model on both sides this is the benchmark's
  |mean(s / s_gt) − 1|; with different models it compares sizes, which raw scale factors cannot.

Where the benchmark differs and we do not follow: it also drops a prediction whose CAD model is not
among the scan's ground-truth models (``cad_appearances.json``), which presumes both sides draw
on one CAD set, and it folds all but its eight most frequent categories into one "other" class.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from common.catalog import SYMMETRIES, symmetry_yaws
from common.geometry import yaw_matrix


@dataclass
class AlignmentConfig:
    """Thresholds of the Scan2CAD alignment accuracy (the benchmark's)."""

    translation_threshold_m: float = 0.2
    """Largest translation error of an aligned model, metres."""
    rotation_threshold_deg: float = 20.0
    """Largest rotation error of an aligned model, degrees."""
    scale_threshold: float = 0.2
    """Largest scale error of an aligned model, as a ratio (0.2 = 20 %)."""
    continuous_samples: int = 36
    """Turns sampled for a body of revolution's symmetry (the benchmark's 36, every 10°)."""


@dataclass
class AlignedObject:
    """One model placed in the world, as the protocol sees it (either side)."""

    id: str
    category: str
    translation: np.ndarray
    """(3,) world position of the bounding-box centre, metres."""
    rotation: np.ndarray
    """(3, 3) rotation of the model's canonical frame into the world."""
    extents: np.ndarray
    """(3,) placed extents along the model's own axes (canonical extents times scale), metres."""
    symmetry: str = "none"
    """Rotational symmetry about the model's up axis, one of common.catalog.SYMMETRIES."""

    def __post_init__(self) -> None:
        self.translation = _array(self.translation, (3,), f"{self.id}.translation")
        self.rotation = _array(self.rotation, (3, 3), f"{self.id}.rotation")
        self.extents = _array(self.extents, (3,), f"{self.id}.extents")
        if np.any(self.extents <= 0):
            raise ValueError(f"{self.id}.extents: expected positive lengths, got {self.extents.tolist()}")
        if self.symmetry not in SYMMETRIES:
            raise ValueError(f"{self.id}.symmetry: expected one of {SYMMETRIES}, got {self.symmetry!r}")


@dataclass
class Alignment:
    """The fate of one ground-truth model: the prediction aligned to it, with its errors, or none."""

    gt_id: str
    category: str
    pred_id: str | None = None
    translation_error_m: float | None = None
    rotation_error_deg: float | None = None
    scale_error: float | None = None


@dataclass
class AlignmentAccuracy:
    """The protocol's figures of one scene and the per-ground-truth alignments behind them."""

    instance_accuracy: float | None
    """Aligned ground-truth models / all of them (None without ground truth)."""
    class_accuracy: float | None
    """Mean over the ground truth's categories of their instance accuracy."""
    per_class: dict[str, dict[str, float | int]]
    """Category -> {"n_good", "n_total", "accuracy"}."""
    n_gt: int
    n_pred: int
    alignments: list[Alignment] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"protocol": "scan2cad", "instance_accuracy": self.instance_accuracy,
                "class_accuracy": self.class_accuracy, "per_class": self.per_class, "n_gt": self.n_gt,
                "n_pred": self.n_pred, "alignments": [asdict(alignment) for alignment in self.alignments]}


def alignment_rotation_error_deg(r_pred: np.ndarray, r_gt: np.ndarray, symmetry: str = "none",
                                 continuous_samples: int = 36) -> float:
    """Angle (degrees) of R_predᵀ·R_gt·R_z(k), minimised over the GT model's symmetry turns k.

    ``r_pred``, ``r_gt`` (3, 3) rotations of canonical frames (z up) into the world.
    """
    r_pred, r_gt = _array(r_pred, (3, 3), "r_pred"), _array(r_gt, (3, 3), "r_gt")
    turned = r_gt @ yaw_matrix(symmetry_yaws(symmetry, continuous_samples))
    cosines = (np.trace(r_pred.T @ turned, axis1=-2, axis2=-1) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cosines.max(), -1.0, 1.0))))


def alignment_scale_error(extents_pred: np.ndarray, extents_gt: np.ndarray) -> float:
    """|mean(e_pred / e_gt) − 1| of placed extents (3,) along the models' own axes (0.2 = 20 %)."""
    extents_pred, extents_gt = _array(extents_pred, (3,), "extents_pred"), _array(extents_gt, (3,), "extents_gt")
    return float(abs(np.mean(extents_pred / extents_gt) - 1))


def alignment_accuracy(truth: list[AlignedObject], predictions: list[AlignedObject],
                       config: AlignmentConfig | None = None) -> AlignmentAccuracy:
    """The Scan2CAD alignment accuracy of ``predictions`` (in their order) against ``truth`` (module docstring)."""
    config = config or AlignmentConfig()
    alignments = [Alignment(gt_id=gt.id, category=gt.category) for gt in truth]
    free = list(range(len(truth)))
    for prediction in predictions:
        for index in free:
            gt = truth[index]
            if gt.category != prediction.category:
                continue
            translation = float(np.linalg.norm(prediction.translation - gt.translation))
            rotation = alignment_rotation_error_deg(prediction.rotation, gt.rotation, gt.symmetry,
                                                    config.continuous_samples)
            scale = alignment_scale_error(prediction.extents, gt.extents)
            if (translation <= config.translation_threshold_m and rotation <= config.rotation_threshold_deg
                    and scale <= config.scale_threshold):
                alignments[index] = Alignment(gt_id=gt.id, category=gt.category, pred_id=prediction.id,
                                              translation_error_m=translation, rotation_error_deg=rotation,
                                              scale_error=scale)
                free.remove(index)
                break
    totals = Counter(gt.category for gt in truth)
    good = Counter(a.category for a in alignments if a.pred_id is not None)
    per_class = {category: {"n_good": good[category], "n_total": total, "accuracy": good[category] / total}
                 for category, total in sorted(totals.items())}
    return AlignmentAccuracy(
        instance_accuracy=sum(good.values()) / len(truth) if truth else None,
        class_accuracy=float(np.mean([c["accuracy"] for c in per_class.values()])) if per_class else None,
        per_class=per_class, n_gt=len(truth), n_pred=len(predictions), alignments=alignments)


def _array(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape or not np.isfinite(array).all():
        raise ValueError(f"{name}: expected finite {shape}, got {array.shape}")
    return array
