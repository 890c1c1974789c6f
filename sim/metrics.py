"""Recomposition and scanning metrics over the ground truth (paper §6.2, made exact in docs/metrics.md).

Predictions are matched one-to-one to ground-truth objects by Hungarian assignment on centre
distance; pairs farther apart than 1 m stay unmatched. Per matched pair: TE (Eq. 10, metres), RE
(Eq. 11: the angle between the rotated x-axes in degrees / 100, minimised over the ground-truth
model's rotational symmetries about z; for a rotationally symmetric ("inf") model the angle
between the rotated z-axes) and SE (Eq. 15, on the OBB extents: catalog extents times scale).
Per scene: CA, PA (TE, RE, SE <= 0.2 and the right category), PE (Eq. 16), GE (Eqs. 17-18: the
chamfer distance between 10k surface samples of the GT model at its pose and of the retrieved
model at the predicted pose, truncated at 1; an unmatched GT object counts 1). The scanning
figures DC, TC and #NBV come from the odometry and the measured compute time.

A placed model maps canonical points x to the world as R(rotation) · (scale ⊙ x) + translation.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from common.catalog import symmetry_yaws
from common.geometry import quat_to_matrix, yaw_matrix
from common.scene_spec import SceneSpec
from sim.model_geometry import ModelGeometry, place_points

_UNMATCHABLE_COST = 1e6
"""Assignment cost of a pair beyond the match radius: larger than any sum of real distances."""


@dataclass
class MetricsConfig:
    """Thresholds of the recomposition metrics (paper §6.2; docs/metrics.md)."""

    match_radius_m: float = 1.0
    """A prediction farther than this from a GT centre cannot be matched to it, metres."""
    pose_threshold: float = 0.2
    """PA bound on each of TE (m), RE (degrees / 100) and SE (ratio), paper §6.2."""
    chamfer_cap_m2: float = 1.0
    """Truncation of each object's chamfer distance in GE, m² (paper Eq. 18)."""


@dataclass
class PlacedModel:
    """A model placed in the world: a GT SceneSpec object or a predicted recomposition object."""

    id: str
    category: str
    translation: np.ndarray
    """World position of the canonical origin, (3,) metres."""
    rotation: np.ndarray
    """Rotation matrix (3, 3)."""
    scale: np.ndarray
    """Multiplies the canonical extents, (3,)."""
    cad_id: str | None = None
    mesh: str | None = None
    """Mesh file path (GT objects of hand-written specs only)."""


@dataclass
class ObjectMatch:
    """The fate of one GT object: its matched prediction and errors, or unmatched (all None)."""

    gt_id: str
    gt_category: str
    pred_id: str | None = None
    pred_category: str | None = None
    te: float | None = None
    """Translation error, metres."""
    re: float | None = None
    """Rotation error, degrees / 100."""
    se: float | None = None
    """Scale error, ratio."""
    chamfer_m2: float | None = None
    """Untruncated chamfer distance, m²."""
    category_correct: bool = False
    pose_correct: bool = False
    """Matched, right category, and TE, RE, SE within the PA threshold."""


@dataclass
class SceneMetrics:
    """Per-scene figures and the per-GT-object matches they were computed from."""

    figures: dict[str, float | int | None]
    """CA, PA, PE, TE, RE, SE, GE, n_gt, n_pred; a mean over no object is None."""
    matches: list[ObjectMatch]

    def to_dict(self) -> dict[str, Any]:
        return {**self.figures, "matches": [asdict(match) for match in self.matches]}


def match_objects(gt_centres: np.ndarray, pred_centres: np.ndarray,
                  max_distance_m: float = 1.0) -> list[tuple[int, int]]:
    """One-to-one (gt index, prediction index) pairs by Hungarian assignment on centre distance.

    ``gt_centres`` (N, 3), ``pred_centres`` (M, 3), metres. Pairs farther apart than
    ``max_distance_m`` are never matched; among assignments, the most pairs, then the smallest
    total distance, win. Sorted by gt index.
    """
    gt_centres, pred_centres = _points(gt_centres, "gt_centres"), _points(pred_centres, "pred_centres")
    if len(gt_centres) == 0 or len(pred_centres) == 0:
        return []
    distance = np.linalg.norm(gt_centres[:, None, :] - pred_centres[None, :, :], axis=-1)
    cost = np.where(distance <= max_distance_m, distance, _UNMATCHABLE_COST)
    rows, cols = linear_sum_assignment(cost)
    return [(int(g), int(p)) for g, p in zip(rows, cols, strict=True) if distance[g, p] <= max_distance_m]


def translation_error(t_pred: np.ndarray, t_gt: np.ndarray) -> float:
    """TE (paper Eq. 10): distance between centres (3,), metres."""
    return float(np.linalg.norm(np.asarray(t_pred, dtype=np.float64) - np.asarray(t_gt, dtype=np.float64)))


def rotation_error(r_pred: np.ndarray, r_gt: np.ndarray, symmetry: str = "none") -> float:
    """RE (paper Eq. 11): angle between the rotated x-axes in degrees / 100 (0.2 = 20°).

    ``r_pred``, ``r_gt`` are (3, 3) rotation matrices. The minimum is taken over the GT model's
    rotational symmetries about its z-axis ("none", "c2", "c4"); for "inf" (a body of
    revolution, whose x-axis means nothing) it is the angle between the rotated z-axes.
    """
    r_pred, r_gt = np.asarray(r_pred, dtype=np.float64), np.asarray(r_gt, dtype=np.float64)
    if r_pred.shape != (3, 3) or r_gt.shape != (3, 3):
        raise ValueError(f"expected (3, 3) rotations, got {r_pred.shape} and {r_gt.shape}")
    if symmetry == "inf":
        cosines = np.array([r_pred[:, 2] @ r_gt[:, 2]])
    else:
        gt_x_axes = (r_gt @ yaw_matrix(symmetry_yaws(symmetry)))[:, :, 0]
        cosines = gt_x_axes @ r_pred[:, 0]
    return float(np.degrees(np.arccos(np.clip(cosines.max(), -1.0, 1.0)))) / 100


def scale_error(extents_pred: np.ndarray, extents_gt: np.ndarray) -> float:
    """SE (paper Eq. 15): ||s_p - s_gt|| / ||s_gt|| on OBB extents (3,), metres."""
    extents_pred = np.asarray(extents_pred, dtype=np.float64)
    extents_gt = np.asarray(extents_gt, dtype=np.float64)
    if extents_pred.shape != (3,) or extents_gt.shape != (3,):
        raise ValueError(f"expected (3,) extents, got {extents_pred.shape} and {extents_gt.shape}")
    return float(np.linalg.norm(extents_pred - extents_gt) / np.linalg.norm(extents_gt))


def chamfer_distance(points_a: np.ndarray, points_b: np.ndarray, tree_a: cKDTree | None = None) -> float:
    """Symmetric chamfer distance, m²: mean squared nearest-neighbour distance a→b plus b→a.

    ``points_a`` (N, 3), ``points_b`` (M, 3), metres; ``tree_a`` may pass a prebuilt tree of
    ``points_a`` (the GT side is the same for every iteration of a scan).
    """
    points_a, points_b = _points(points_a, "points_a"), _points(points_b, "points_b")
    if len(points_a) == 0 or len(points_b) == 0:
        raise ValueError("chamfer_distance: both point sets must be non-empty")
    a_to_b, _ = cKDTree(points_b).query(points_a)
    b_to_a, _ = (tree_a or cKDTree(points_a)).query(points_b)
    return float(np.mean(a_to_b**2) + np.mean(b_to_a**2))


class RecompositionScorer:
    """Scores recompositions of one GT scene; the GT side (samples, trees) is prepared once."""

    def __init__(self, spec: SceneSpec | list[PlacedModel], geometry: ModelGeometry,
                 config: MetricsConfig | None = None):
        """``spec`` is the room's SceneSpec, or its objects already placed (ground truth read from
        another format, such as a Scan2CAD annotation)."""
        self.config = config or MetricsConfig()
        self.geometry = geometry
        self.gt = list(spec) if isinstance(spec, list) else [
            PlacedModel(id=o.id, category=o.category, translation=np.asarray(o.translation, dtype=np.float64),
                        rotation=quat_to_matrix(o.rotation), scale=np.asarray(o.scale, dtype=np.float64),
                        cad_id=o.cad_id, mesh=o.mesh) for o in spec.objects]
        self._gt_trees: dict[str, cKDTree] = {}
        self._chamfers: dict[tuple, float] = {}

    def _world_points(self, model: PlacedModel) -> np.ndarray:
        points = self.geometry.surface_points(cad_id=model.cad_id, mesh=model.mesh)
        return place_points(points, model.rotation, model.scale, model.translation)

    def _gt_tree(self, model: PlacedModel) -> cKDTree:
        if model.id not in self._gt_trees:
            self._gt_trees[model.id] = cKDTree(self._world_points(model))
        return self._gt_trees[model.id]

    def _chamfer(self, gt: PlacedModel, pred: PlacedModel) -> float:
        """CD of a GT object and a prediction, remembered: most objects keep their pose between
        the iterations of a scan."""
        key = (gt.id, pred.cad_id, pred.translation.tobytes(), pred.rotation.tobytes(), pred.scale.tobytes())
        if key not in self._chamfers:
            tree = self._gt_tree(gt)
            self._chamfers[key] = chamfer_distance(tree.data, self._world_points(pred), tree_a=tree)
        return self._chamfers[key]

    def _extents(self, model: PlacedModel) -> np.ndarray:
        return self.geometry.extents(cad_id=model.cad_id, mesh=model.mesh) * model.scale

    def _match(self, gt: PlacedModel, pred: PlacedModel) -> ObjectMatch:
        te = translation_error(pred.translation, gt.translation)
        re = rotation_error(pred.rotation, gt.rotation, self.geometry.symmetry(cad_id=gt.cad_id, mesh=gt.mesh))
        se = scale_error(self._extents(pred), self._extents(gt))
        chamfer = self._chamfer(gt, pred)
        category_correct = pred.category == gt.category
        threshold = self.config.pose_threshold
        return ObjectMatch(gt_id=gt.id, gt_category=gt.category, pred_id=pred.id, pred_category=pred.category,
                           te=te, re=re, se=se, chamfer_m2=chamfer, category_correct=category_correct,
                           pose_correct=category_correct and max(te, re, se) <= threshold)

    def score(self, recomposition: dict[str, Any]) -> SceneMetrics:
        """Figures of a ``recomposition.json`` dict (docs/conventions.md) against this scene's GT."""
        predictions = parse_predictions(recomposition)
        pairs = match_objects(np.array([g.translation for g in self.gt]).reshape(-1, 3),
                              np.array([p.translation for p in predictions]).reshape(-1, 3),
                              self.config.match_radius_m)
        matched = {g: self._match(self.gt[g], predictions[p]) for g, p in pairs}
        matches = [matched.get(i, ObjectMatch(gt_id=g.id, gt_category=g.category)) for i, g in enumerate(self.gt)]
        return SceneMetrics(figures=self._figures(matches, len(predictions)), matches=matches)

    def _figures(self, matches: list[ObjectMatch], n_pred: int) -> dict[str, float | int | None]:
        n_gt = len(matches)
        found = [m for m in matches if m.pred_id is not None]
        cap = self.config.chamfer_cap_m2
        truncated = [min(m.chamfer_m2, cap) if m.pred_id is not None else cap for m in matches]

        def over_gt(values: list[float]) -> float | None:
            return float(np.sum(values) / n_gt) if n_gt else None

        def over_found(values: list[float]) -> float | None:
            return float(np.mean(values)) if found else None

        return {"CA": over_gt([m.category_correct for m in matches]),
                "PA": over_gt([m.pose_correct for m in matches]),
                "PE": over_found([m.te + m.re + m.se for m in found]),
                "TE": over_found([m.te for m in found]),
                "RE": over_found([m.re for m in found]),
                "SE": over_found([m.se for m in found]),
                "GE": over_gt(truncated),
                "n_gt": n_gt, "n_pred": n_pred}


def recomposition_metrics(spec: SceneSpec | list[PlacedModel], recomposition: dict[str, Any], geometry: ModelGeometry,
                          config: MetricsConfig | None = None) -> SceneMetrics:
    """CA, PA, PE, TE, RE, SE, GE, n_gt, n_pred and the matches of one recomposition (docs/metrics.md)
    against a SceneSpec or placed ground-truth models (:class:`RecompositionScorer`)."""
    return RecompositionScorer(spec, geometry, config).score(recomposition)


def parse_predictions(recomposition: dict[str, Any]) -> list[PlacedModel]:
    """The placed objects of a ``recomposition.json`` dict; ValueError names a bad entry."""
    if not isinstance(recomposition, dict) or not isinstance(recomposition.get("objects", []), list):
        raise ValueError("recomposition: expected {'objects': [...], ...}")
    predictions = []
    for i, raw in enumerate(recomposition.get("objects", [])):
        where = f"recomposition.objects[{i}]"
        if not isinstance(raw, dict) or not isinstance(raw.get("cad_id"), str) or not raw["cad_id"]:
            raise ValueError(f"{where}: expected an object with a cad_id, got {raw!r}")
        rotation = _vector(raw.get("rotation", [1, 0, 0, 0]), 4, f"{where}.rotation")
        scale = _vector(raw.get("scale", [1, 1, 1]), 3, f"{where}.scale")
        if np.any(scale <= 0) or np.linalg.norm(rotation) < 1e-9:
            raise ValueError(f"{where}: scale must be positive and rotation non-zero")
        predictions.append(PlacedModel(
            id=str(raw.get("id", i)), category=str(raw.get("category", "")), cad_id=raw["cad_id"],
            translation=_vector(raw.get("translation"), 3, f"{where}.translation"),
            rotation=quat_to_matrix(rotation), scale=scale))
    return predictions


@dataclass
class MotionConfig:
    """The simulated base's motion model behind TC (docs/metrics.md)."""

    speed_m_s: float = 0.5
    """Driving speed, m/s."""
    turn_rate_rad_s: float = math.pi / 2
    """Turning rate in place, rad/s (90°/s)."""


def motion_time_s(distance_m: float, turned_rad: float, config: MotionConfig | None = None) -> float:
    """Simulated motion time, seconds, of driving ``distance_m`` and turning ``turned_rad`` in total."""
    if distance_m < 0 or turned_rad < 0:
        raise ValueError(f"expected non-negative distance and turn, got {distance_m}, {turned_rad}")
    config = config or MotionConfig()
    return distance_m / config.speed_m_s + turned_rad / config.turn_rate_rad_s


def scanning_figures(distance_m: float, motion_s: float, compute_s: float, n_goals: int) -> dict[str, float | int]:
    """DC (m), TC (min) and NBV of a scan (paper §6.2; docs/metrics.md).

    ``distance_m`` and ``motion_s`` are the scan's final cumulative odometry, ``compute_s`` the
    measured compute time on the loop's critical path (seconds), ``n_goals`` the goals executed.
    """
    if min(distance_m, motion_s, compute_s) < 0 or n_goals < 0:
        raise ValueError(f"expected non-negative figures, got {distance_m}, {motion_s}, {compute_s}, {n_goals}")
    return {"DC": float(distance_m), "TC": (motion_s + compute_s) / 60.0, "NBV": int(n_goals)}


def _points(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name}: expected (N, 3), got {points.shape}")
    return points


def _vector(value: Any, size: int, where: str) -> np.ndarray:
    try:
        vector = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        vector = None
    if not isinstance(value, (list, tuple)) or vector is None or vector.shape != (size,) \
            or not np.isfinite(vector).all():
        raise ValueError(f"{where}: expected {size} finite numbers, got {value!r}")
    return vector
