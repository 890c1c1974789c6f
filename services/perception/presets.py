"""Perception implementations by name: the preset registry behind a request's ``preset``.

A preset offers a pose estimator (paper §4.2), a relation optimiser (§4.3), or both, built
lazily from the service config on a device. A request's ``preset`` names one; "" picks the
highest-ranked preset that is available for the method (e.g. whose weights exist) and offers it.
Availability is per method, since one preset's methods may have separate weights::

    PRESETS["learned"] = Preset(rank=10, pose=OccupancyFeatured.learned, relate=RGCNRelation.from_config,
                                available=lambda method: weights[method].is_file())
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from common.messages import Layout
from common.rpc_messages import GraphObject, ObjectScan, PoseResult
from services.perception.classical_pose import ClassicalPoseConfig, classical_pose, occupancy_descriptor
from services.perception.pose.infer import PLAIN_CHAMFER_WEIGHTS, SHIPPED_POSE_WEIGHTS, LearnedPose
from services.perception.relate_classical import ClassicalRelate, RelateResult
from services.perception.rgcn.infer import SHIPPED_RGCN_WEIGHTS, RGCNRelation

if TYPE_CHECKING:
    from services.perception.worker import PerceptionConfig

METHODS = ("pose", "relate")


class PoseEstimator(Protocol):
    """Amodal OBB and shape feature of each object scan (paper §4.2)."""

    def estimate(self, scans: Sequence[ObjectScan], floor_z: float) -> list[PoseResult]:
        """One result per scan, in order, with the scan's id."""


class RelationOptimiser(Protocol):
    """Refined boxes, correlations and support relations of a scene graph (paper §4.3)."""

    def relate(self, objects: Sequence[GraphObject], layout: Layout) -> RelateResult:
        """Results in ``objects`` order."""


@dataclass(frozen=True)
class Preset:
    """One implementation of some of the perception methods."""

    rank: int
    """Preference when a request names no preset: the highest-ranked available one serves it."""
    pose: Callable[[PerceptionConfig, str], PoseEstimator] | None = None
    """Builds the pose estimator from the service config and a device ("cpu", "cuda"), if offered."""
    relate: Callable[[PerceptionConfig, str], RelationOptimiser] | None = None
    """Builds the relation optimiser, if offered."""
    available: Callable[[str], bool] = lambda method: True
    """Whether its ``method`` can be built here (e.g. that method's trained weights are installed)."""

    def offers(self, method: str) -> bool:
        return getattr(self, method) is not None


class ClassicalPose:
    """The minimum-area-rectangle OBB and occupancy descriptor (:mod:`services.perception.classical_pose`)."""

    def __init__(self, config: ClassicalPoseConfig):
        self.config = config

    @classmethod
    def from_config(cls, config: PerceptionConfig, device: str) -> ClassicalPose:
        return cls(config.classical_pose)

    def estimate(self, scans: Sequence[ObjectScan], floor_z: float) -> list[PoseResult]:
        results = []
        for scan in scans:
            box, feature = classical_pose(scan.points, floor_z, scan.category_scores, self.config)
            results.append(PoseResult(id=scan.id, obb=box, feature=feature))
        return results


class ClassicalRelation:
    """Direct minimisation of the relation losses (:mod:`services.perception.relate_classical`)."""

    def __init__(self, optimiser: ClassicalRelate):
        self.optimiser = optimiser

    @classmethod
    def from_config(cls, config: PerceptionConfig, device: str) -> ClassicalRelation:
        return cls(ClassicalRelate(config.classical_relate, device))

    def relate(self, objects: Sequence[GraphObject], layout: Layout) -> RelateResult:
        return self.optimiser.relate([obj.obb for obj in objects], layout)


class OccupancyFeatured:
    """A pose estimator whose shape feature is the occupancy descriptor of the cloud in its own box.

    The shipped RGCN was trained on these descriptors (:mod:`services.perception.rgcn.training.data`), not
    on the pose network's global feature f, so the learned presets serve the descriptor in the
    network's box as the feature that ``relate`` consumes.
    """

    def __init__(self, estimator: PoseEstimator, cells: int):
        self.estimator, self.cells = estimator, cells

    @classmethod
    def learned(cls, config: PerceptionConfig, device: str, weights: Path | None = None) -> OccupancyFeatured:
        return cls(LearnedPose.from_config(config, device, weights), config.classical_pose.descriptor_cells)

    def estimate(self, scans: Sequence[ObjectScan], floor_z: float) -> list[PoseResult]:
        results = self.estimator.estimate(scans, floor_z)
        return [replace(result, feature=occupancy_descriptor(np.asarray(scan.points, np.float64), result.obb, self.cells))
                for scan, result in zip(scans, results, strict=True)]


LEARNED_WEIGHTS: dict[str, Path] = {
    "pose": SHIPPED_POSE_WEIGHTS,
    "relate": SHIPPED_RGCN_WEIGHTS,
}
"""The weights file each method of the "learned" preset needs."""

PRESETS: dict[str, Preset] = {
    "classical": Preset(rank=0, pose=ClassicalPose.from_config, relate=ClassicalRelation.from_config),
    "learned": Preset(rank=10, pose=OccupancyFeatured.learned,
                      relate=RGCNRelation.from_config,
                      available=lambda method: LEARNED_WEIGHTS[method].is_file()),
    "no-pose-weight": Preset(rank=-10, pose=partial(OccupancyFeatured.learned, weights=PLAIN_CHAMFER_WEIGHTS),
                             available=lambda method: PLAIN_CHAMFER_WEIGHTS.is_file()),
}
"""Preset name -> implementation."""


class UnknownPreset(LookupError):
    """No preset of that name offers the method (or none is available)."""


def choose_preset(method: str, requested: str, presets: dict[str, Preset] | None = None) -> str:
    """The preset that serves ``method`` for a request naming ``requested`` ("" = best available)."""
    presets = PRESETS if presets is None else presets
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if requested:
        preset = presets.get(requested)
        if preset is None or not preset.offers(method):
            offering = sorted(name for name, p in presets.items() if p.offers(method))
            raise UnknownPreset(f"no preset {requested!r} for {method}; known: {', '.join(offering)}")
        if not preset.available(method):
            raise UnknownPreset(f"preset {requested!r} is not available here for {method} (missing weights?)")
        return requested
    ready = [(p.rank, name) for name, p in presets.items() if p.offers(method) and p.available(method)]
    if not ready:
        raise UnknownPreset(f"no available preset offers {method}")
    return max(ready)[1]


def build(method: str, name: str, config: PerceptionConfig, device: str, presets: dict[str, Preset] | None = None) -> Any:
    """The ``method`` implementation of preset ``name``."""
    presets = PRESETS if presets is None else presets
    return getattr(presets[name], method)(config, device)
