"""Tracked objects: per-instance partial clouds with category votes and versions (paper §3).

Every frame, each detection is associated with a tracked object (:mod:`.association`) or starts
a new one, except a fragment: a detection the one-to-one assignment left over that lies within
(``fragment_min_contact``) an object another detection of the frame took, with agreeing
categories, is the same instance split in two by the segmenter and joins that object too; its points join the object's cloud voxel by voxel (one point per voxel of
``voxel_m``; when a cloud outgrows ``max_points`` its voxel grows until it fits, so the memory per
object is bounded) and its score, spread over its category distribution, joins the object's votes. Once per view
(:meth:`ObjectTracker.finalize_view`) the clouds that changed are cleaned by statistical outlier
removal, split where they fall apart into distant components, objects that are one instance seen
twice are merged, and versions are updated.

Splitting separates the components of a cloud that an empty gap of ``split_cell_m`` divides
and whose footprints on the floor are apart (a wrong association glued two instances side by
side; parts above one another, a plant's pot and foliage, stay one object). Merging re-associates
objects: a pair merges when the association score of one against the other (surface contact or
box overlap, times the agreement of both objects' category votes) reaches ``merge_min_score``,
under a cannot-link rule: objects detected in the same frame are distinct instances (a segmenter
gives one label per instance and the assignment is one-to-one), so they do not merge on contact
or box overlap. A duplicate of one instance is never co-observed with it, while adjacent
instances usually are. A learned segmenter does split an instance now and then, so the rule
yields to containment: co-observed objects merge when one lies within the other
(``fragment_min_contact``) and their categories agree (``fragment_min_agreement``); adjacent
instances touch along an interface only. The scene state reports the objects seen in
``report_min_frames`` frames or holding ``report_min_points`` points; the others are tracked
until they qualify (a one-frame blip of the segmenter is no object).

An object's ``version`` changes only when its cloud changes materially (more than
``version_change_fraction`` of its coarse voxels gained or lost since the last version, or its box
moved by more than ``version_box_change_m``), so downstream services can cache by version.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.messages import Layout
from services.fusion.association import (
    AssociationConfig,
    Footprint,
    assign,
    association_scores,
    box_gaps,
    box_overlap_fractions,
    distribution_agreement,
)
from services.fusion.intake import Detection
from services.fusion.object_cloud import connected_components, off_structure, statistical_inliers
from services.fusion.voxels import (
    column_bounds,
    contains_sorted,
    touching_fraction,
    voxel_downsample,
    voxel_keys,
)


@dataclass
class ObjectConfig:
    """Object tracking, fusion and per-view cleaning."""

    association: AssociationConfig = field(default_factory=AssociationConfig)
    """How detections find their objects (also the merge score)."""
    voxel_m: float = 0.015
    """Voxel side of the fused object clouds (1-2 cm), metres."""
    max_points: int = 8000
    """Per-object cap: a larger cloud is re-voxelised with a voxel ``voxel_growth`` times larger."""
    voxel_growth: float = 1.25
    """Factor by which an over-full object's voxel grows."""
    min_detection_points: int = 30
    """Detections with fewer back-projected points (after the structure bands) are ignored."""
    floor_margin_m: float = 0.03
    """Points of a detection or cloud this close above the floor are the floor a mask bled onto, m."""
    wall_margin_m: float = 0.05
    """Points this close to a wall's plane (either side) are the wall a mask bled onto, metres."""
    outlier_neighbours: int = 8
    """k of the statistical outlier removal."""
    outlier_std_ratio: float = 2.0
    """Points whose mean k-neighbour distance exceeds the mean by this many standard deviations go..."""
    outlier_min_distance_m: float = 0.05
    """... and exceeds this (thin parts are sparse, not noise), metres."""
    split_cell_m: float = 0.25
    """A cloud splits where an empty gap of at least one cell of this side separates its parts and
    their footprints (boxes on the floor plane) are apart, metres."""
    min_split_points: int = 100
    """A split-off part with at least this many points becomes its own object; smaller ones are dropped."""
    merge_min_score: float = 0.15
    """Never co-observed objects merge when their association score, either way round and with the
    category cue from both objects' votes, reaches this."""
    fragment_min_contact: float = 0.9
    """A detection whose coarse voxels touch an object's for at least this fraction lies within it:
    when another detection of the same frame took that object, it is a fragment of the same instance
    (the segmenter split it) and joins it too; and an object lying within another merges with it even
    when both were detected in one frame (the cannot-link rule yields to containment)."""
    fragment_min_agreement: float = 0.5
    """... when the two category distributions agree at least this much (Bhattacharyya coefficient),
    so that a cushion-like part of another category stays apart."""
    report_min_frames: int = 2
    """Objects detected in fewer frames and smaller than ``report_min_points`` are tracked but not
    reported (a one-frame blip of the segmenter is no object until it is seen again)..."""
    report_min_points: int = 1000
    """... while an object this large seen once is (a whole face in one view)."""
    min_object_points: int = 50
    """Objects left with fewer points after cleaning are dropped."""
    version_change_fraction: float = 0.1
    """Fraction of the cloud's coarse voxels (association.voxel_m) gained or lost since the last
    version that makes a new version (fine voxels churn with depth noise, coarse ones settle:
    re-observing a surface changes 5-8 % of them in simulation, a newly seen face far more)."""
    version_box_change_m: float = 0.02
    """Box corner displacement that makes a new version, metres."""


@dataclass
class TrackedObject:
    """One instance: its fused cloud, votes, observation count and version bookkeeping."""

    id: int
    voxel_m: float
    """This object's current voxel side (grows with the cap), metres."""
    keys: np.ndarray
    """Sorted voxel keys (N,) int64 of the cloud at ``voxel_m``."""
    points: np.ndarray
    """(N, 3) float32 world points, one per voxel, in key order."""
    coarse_keys: np.ndarray
    """Sorted unique coarse voxel keys of everything observed (association's contact cue)."""
    lower: np.ndarray
    """(3,) box minimum, world metres."""
    upper: np.ndarray
    """(3,) box maximum, world metres."""
    votes: dict[str, float] = field(default_factory=dict)
    """Accumulated segmenter score per category."""
    n_frames: int = 0
    """Frames it was detected in."""
    coobserved: set[int] = field(default_factory=set)
    """Ids of objects detected in the same frame as this one (cannot-link for merging)."""
    version: int = 0
    version_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """Sorted coarse voxel keys of the cloud when the version was last set."""
    version_lower: np.ndarray = field(default_factory=lambda: np.zeros(3))
    version_upper: np.ndarray = field(default_factory=lambda: np.zeros(3))
    dirty: bool = True
    """The cloud changed since the last per-view cleaning."""

    @property
    def footprint(self) -> Footprint:
        return Footprint(self.coarse_keys, self.lower, self.upper)

    def probabilities(self) -> dict[str, float]:
        """Votes normalised to sum 1."""
        total = sum(self.votes.values())
        return {category: vote / total for category, vote in sorted(self.votes.items())} if total > 0 else {}

    @property
    def category(self) -> str:
        """The category with the most votes ("" if none)."""
        return max(sorted(self.votes), key=self.votes.__getitem__) if self.votes else ""

    @property
    def nbytes(self) -> int:
        return self.keys.nbytes + self.points.nbytes + self.coarse_keys.nbytes

    def to_state(self) -> dict[str, Any]:
        state = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        state["coobserved"] = sorted(self.coobserved)
        return state

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> TrackedObject:
        obj = cls(**state)
        obj.coobserved = set(state["coobserved"])
        return obj


def _distribution(detection: Detection) -> dict[str, float]:
    """A detection's category distribution (all of it on its category when it gives none)."""
    return detection.category_scores or {detection.category: 1.0}


def _new_object(object_id: int, points: np.ndarray, coarse_keys: np.ndarray, voxel_m: float) -> TrackedObject:
    keys, cloud = voxel_downsample(points, voxel_m)
    lower, upper = column_bounds(cloud)
    return TrackedObject(id=object_id, voxel_m=voxel_m, keys=keys, points=cloud.astype(np.float32),
                         coarse_keys=coarse_keys, lower=lower, upper=upper)


class ObjectTracker:
    """All tracked objects of a scan."""

    def __init__(self, config: ObjectConfig | None = None) -> None:
        self.config = config or ObjectConfig()
        self.objects: dict[int, TrackedObject] = {}
        self.next_id = 1

    # ------------------------------------------------------------ per frame

    def integrate(self, detections: list[Detection], structure: Layout | None = None) -> dict[int, int]:
        """Associate and fuse one frame's detections, less their points on ``structure`` (the floor
        and walls known so far); returns frame label -> object id."""
        config = self.config
        if structure is not None:
            detections = [dataclasses.replace(d, points=d.points[self._off_structure(d.points, structure)])
                          for d in detections]
        usable = [d for d in detections if len(d.points) >= config.min_detection_points]
        footprints = [Footprint.of_points(d.points, config.association.voxel_m) for d in usable]
        tracked = list(self.objects.values())
        scores = association_scores(footprints, [d.category for d in usable], [o.footprint for o in tracked],
                                    [o.probabilities() for o in tracked], config.association)
        assignment = self._join_fragments(assign(scores, config.association.min_score), usable, footprints, tracked)
        labels_to_ids: dict[int, int] = {}
        detected: set[int] = set()
        for detection, footprint, index in zip(usable, footprints, assignment.tolist(), strict=True):
            if index >= 0:
                obj = tracked[index]
                self._absorb(obj, detection.points, footprint.coarse_keys)
            else:
                obj = _new_object(self.next_id, detection.points, footprint.coarse_keys, config.voxel_m)
                self.next_id += 1
                self._cap(obj)
                self.objects[obj.id] = obj
            for category, probability in _distribution(detection).items():
                obj.votes[category] = obj.votes.get(category, 0.0) + detection.score * probability
            if obj.id not in detected:
                obj.n_frames += 1
                detected.add(obj.id)
            labels_to_ids[detection.label] = obj.id
        seen = set(labels_to_ids.values())
        for object_id in seen:
            self.objects[object_id].coobserved |= seen - {object_id}
        return labels_to_ids

    def _join_fragments(self, assignment: np.ndarray, detections: list[Detection], footprints: list[Footprint],
                        tracked: list[TrackedObject]) -> np.ndarray:
        """``assignment`` with each unassigned detection that lies within an object another detection
        of the frame took (``fragment_min_contact``, ``fragment_min_agreement``) given to that object."""
        config = self.config
        taken = sorted(set(assignment[assignment >= 0].tolist()))
        joined = assignment.copy()
        for d in np.flatnonzero(assignment < 0).tolist():
            best, best_contact = -1, config.fragment_min_contact
            for index in taken:
                obj = tracked[index]
                if box_gaps(footprints[d].lower[None], footprints[d].upper[None], obj.lower[None],
                            obj.upper[None])[0, 0] > config.association.gate_m:
                    continue
                contact = touching_fraction(footprints[d].coarse_keys, obj.coarse_keys)
                if (contact >= best_contact and distribution_agreement(_distribution(detections[d]), obj.probabilities())
                        >= config.fragment_min_agreement):
                    best, best_contact = index, contact
            joined[d] = best
        return joined

    def reported(self) -> list[TrackedObject]:
        """The objects the scene state holds, by id: those detected in ``report_min_frames`` frames or
        holding ``report_min_points`` points."""
        return [obj for obj in sorted(self.objects.values(), key=lambda o: o.id)
                if obj.n_frames >= self.config.report_min_frames or len(obj.points) >= self.config.report_min_points]

    def _absorb(self, obj: TrackedObject, points: np.ndarray, coarse_keys: np.ndarray) -> None:
        """Add the points of voxels ``obj`` does not hold yet."""
        keys, first = np.unique(voxel_keys(points, obj.voxel_m), return_index=True)
        new = ~contains_sorted(obj.keys, keys)
        if new.any():
            positions = np.searchsorted(obj.keys, keys[new])
            added = points[first[new]].astype(np.float32)
            obj.keys = np.insert(obj.keys, positions, keys[new])
            obj.points = np.insert(obj.points, positions, added, axis=0)
            lower, upper = column_bounds(added)
            obj.lower, obj.upper = np.minimum(obj.lower, lower), np.maximum(obj.upper, upper)
            obj.dirty = True
            self._cap(obj)
        obj.coarse_keys = np.union1d(obj.coarse_keys, coarse_keys)

    def _cap(self, obj: TrackedObject) -> None:
        """Grow the object's voxel until its cloud holds at most ``max_points`` points."""
        while len(obj.points) > self.config.max_points:
            obj.voxel_m *= self.config.voxel_growth
            obj.keys, obj.points = voxel_downsample(obj.points, obj.voxel_m)

    # ------------------------------------------------------------ per view

    def _off_structure(self, points: np.ndarray, structure: Layout) -> np.ndarray:
        return off_structure(points, structure.floor_z, structure.walls, self.config.floor_margin_m,
                             self.config.wall_margin_m)

    def finalize_view(self, structure: Layout | None = None) -> None:
        """Clean changed clouds (``structure``'s floor and walls out, outliers out), split and merge
        objects, drop debris, update versions."""
        for obj in [o for o in self.objects.values() if o.dirty]:
            if structure is not None:
                self._keep(obj, self._off_structure(obj.points, structure))
            self._keep(obj, statistical_inliers(obj.points, self.config.outlier_neighbours,
                                                self.config.outlier_std_ratio, self.config.outlier_min_distance_m))
            self._split(obj)
        self._merge_duplicates()
        for obj in list(self.objects.values()):
            if len(obj.points) < self.config.min_object_points:
                self._forget(obj.id)
                continue
            self._update_version(obj)
            obj.dirty = False

    def _keep(self, obj: TrackedObject, keep: np.ndarray) -> None:
        """Keep only the points where ``keep``; box and coarse voxels follow the cloud."""
        removed = int((~keep).sum())
        if removed == 0:
            return
        obj.keys, obj.points = obj.keys[keep], obj.points[keep]
        if len(obj.points):
            obj.lower, obj.upper = column_bounds(obj.points)
            obj.coarse_keys, _ = voxel_downsample(obj.points, self.config.association.voxel_m)

    def _split(self, obj: TrackedObject) -> None:
        """Separate components apart from the main one: big ones become objects, small ones go."""
        components = connected_components(obj.points, self.config.split_cell_m)
        if len(components) == 0 or components.max() == 0:
            return
        main_lower, main_upper = column_bounds(obj.points[components == 0, :2])
        keep = components == 0
        margin = self.config.association.box_margin_m
        for component in range(1, int(components.max()) + 1):
            part = obj.points[components == component]
            lower, upper = column_bounds(part[:, :2])
            gap = box_gaps(lower[None] - margin, upper[None] + margin,
                           main_lower[None] - margin, main_upper[None] + margin)[0, 0]
            if gap == 0:
                keep |= components == component
                continue
            if len(part) < self.config.min_split_points:
                continue
            coarse, _ = voxel_downsample(part, self.config.association.voxel_m)
            child = _new_object(self.next_id, part, coarse, obj.voxel_m)
            self.next_id += 1
            share = len(part) / len(obj.points)
            child.votes = {category: vote * share for category, vote in obj.votes.items()}
            child.n_frames = obj.n_frames
            child.coobserved = set(obj.coobserved)
            for other in child.coobserved:
                self.objects[other].coobserved.add(child.id)
            self.objects[child.id] = child
        self._keep(obj, keep)

    def _merge_duplicates(self) -> None:
        """Merge pairs that are one instance seen apart, best pair first, until none is left; the
        older id lives on (downstream has seen it longer)."""
        while (pair := self._best_merge()) is not None:
            keep, gone = sorted(pair, key=lambda o: o.id)
            self._absorb(keep, gone.points, gone.coarse_keys)
            for category, vote in gone.votes.items():
                keep.votes[category] = keep.votes.get(category, 0.0) + vote
            keep.n_frames += gone.n_frames
            keep.coobserved |= gone.coobserved - {keep.id}
            for other in gone.coobserved:
                self.objects[other].coobserved.add(keep.id)
            self._forget(gone.id)

    def _best_merge(self) -> tuple[TrackedObject, TrackedObject] | None:
        """The never co-observed pair with the highest association score (either way round), if it
        reaches ``merge_min_score``."""
        config, association = self.config, self.config.association
        tracked = sorted(self.objects.values(), key=lambda o: o.id)
        if len(tracked) < 2:
            return None
        lower = np.array([o.lower for o in tracked])
        upper = np.array([o.upper for o in tracked])
        near = box_gaps(lower, upper, lower, upper) <= association.gate_m
        overlaps = box_overlap_fractions(lower, upper, lower, upper, association.box_margin_m)
        best, best_score = None, config.merge_min_score
        for i, j in zip(*np.nonzero(np.triu(near, k=1)), strict=True):
            a, b = tracked[i], tracked[j]
            contact = max(touching_fraction(a.coarse_keys, b.coarse_keys), touching_fraction(b.coarse_keys, a.coarse_keys))
            agreement = distribution_agreement(a.probabilities(), b.probabilities())
            if b.id in a.coobserved:
                if contact < config.fragment_min_contact or agreement < config.fragment_min_agreement:
                    continue
                score = contact * agreement
            else:
                geometry = max(contact, association.box_weight * min(max(overlaps[i, j], overlaps[j, i]), 1.0))
                score = geometry * (1.0 - association.category_weight + association.category_weight * agreement)
            if score >= best_score:
                best, best_score = (a, b), score
        return best

    def _forget(self, object_id: int) -> None:
        self.objects.pop(object_id)
        for obj in self.objects.values():
            obj.coobserved.discard(object_id)

    def _update_version(self, obj: TrackedObject) -> None:
        """A new version when the cloud's coarse voxels or its box changed materially."""
        keys, _ = voxel_downsample(obj.points, self.config.association.voxel_m)
        changed = len(np.setxor1d(keys, obj.version_keys, assume_unique=True))
        material = changed > self.config.version_change_fraction * max(len(obj.version_keys), 1)
        moved = max(np.abs(obj.lower - obj.version_lower).max(), np.abs(obj.upper - obj.version_upper).max())
        if obj.version == 0 or material or moved > self.config.version_box_change_m:
            obj.version += 1
            obj.version_keys = keys
            obj.version_lower, obj.version_upper = obj.lower.copy(), obj.upper.copy()

    # ------------------------------------------------------------ memory and checkpoints

    @property
    def nbytes(self) -> int:
        """Bytes of all object clouds and voxel sets."""
        return sum(obj.nbytes for obj in self.objects.values())

    def to_state(self) -> dict[str, Any]:
        return {"next_id": self.next_id, "objects": [obj.to_state() for obj in self.objects.values()]}

    def load_state(self, state: dict[str, Any]) -> None:
        self.next_id = int(state["next_id"])
        self.objects = {int(s["id"]): TrackedObject.from_state(s) for s in state["objects"]}
