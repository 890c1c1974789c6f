"""Relation geometry of boxes, walls and the floor (paper §4.3, Eqs. 3, 5-7, 9-11).

Shared by perception (the relation losses and the classical optimisation), the planner (support
and correlation relations for the NBV) and the benchmarks. Boxes are given as arrays: centres
(..., 3), rotation matrices (..., 3, 3) and full extents (..., 3), world frame, metres (docs/conventions.md;
:func:`boxes_of` converts :class:`common.obb.OBB` lists). Every function that a loss needs takes
numpy arrays *or* torch tensors and answers in kind, so autograd flows through it; torch is
imported only when a tensor comes in (``common`` stays free of torch).

- Support relations (Fig. 6): boxes and centroids are projected onto the floor; a box supports
  another when the other's projected centroid lies inside its projection and the other's
  centroid lies above its top face — among such boxes the highest top wins, the floor otherwise.
  (The paper compares centroid heights; requiring the centroid above the supporter's top face
  keeps a chair pushed under a table from standing "on" it.)
- Support distance SD (Eq. 3): the absolute value of the smallest signed distance from the upper
  box's bottom surface to the plane of the lower box's top face (positive = levitation, negative
  = penetration), and the accumulated support distance d_s along the chain down to the floor.
- Correlation ground truth (Eqs. 9-11): C = exp(w_S SD + w_T TE + w_R RE), SD = 1 for a pair with
  no support relation, TE the centre distance, RE the angle between the x-axes in degrees / 100
  (as docs/metrics.md reads Eq. 11); the diagonal is 1.
- Soft volumetric IoU (Eq. 5, 10³ grid): the intersection volume is integrated on a 10 x 10 x 10
  grid spanning the overlap of the two boxes' axis-aligned bounds, with a partial-volume
  occupancy — per box axis a ramp of the signed distance to the faces, one cell wide, clamped to
  [0, 1], which is the exact cell coverage of an axis-aligned face — so identical boxes give 1,
  disjoint boxes 0, and the value has gradients wherever a face crosses a cell; the union is
  the exact volumes' sum minus the intersection.
- Wall orientation error d_w (Eq. 7): the smallest rotation about z that makes the box's x- or
  y-axis parallel or perpendicular to the wall, in [0, pi/4] radians.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from common.obb import CORNER_SIGNS, OBB

Array = Any
"""A numpy array or a torch tensor."""


@dataclass(frozen=True)
class CorrelationWeights:
    """Weights of the correlation ground truth (paper Eq. 9)."""

    support: float = -0.6
    """w_S, multiplies the support distance SD (m; 1 when there is no support relation)."""
    translation: float = -0.2
    """w_T, multiplies the centre distance TE (m)."""
    rotation: float = -1.0
    """w_R, multiplies the x-axis angle RE (degrees / 100)."""


NO_SUPPORT_SD = 1.0
"""SD of a pair without a support relation in Eq. 9."""


def array_namespace(*arrays: Array) -> ModuleType:
    """numpy, or torch when any argument is a torch tensor (torch is imported only then)."""
    for array in arrays:
        if type(array).__module__.split(".")[0] == "torch":
            import torch

            return torch
    return np


def _as(xp: ModuleType, values: Array, like: Array | None = None) -> Array:
    """``values`` as an array of namespace ``xp`` (float64 for numpy; ``like``'s dtype and device for torch)."""
    if xp is np:
        return np.asarray(values, dtype=np.float64)
    if like is None:
        return xp.as_tensor(values, dtype=xp.float64)
    return xp.as_tensor(values, dtype=like.dtype, device=like.device)


def _numpy(array: Array) -> np.ndarray:
    """A numpy copy of an array or tensor, detached from any autograd graph."""
    if isinstance(array, np.ndarray):
        return array
    return array.detach().cpu().numpy()


def _index(xp: ModuleType, indices: np.ndarray, like: Array) -> Array:
    """Integer ``indices`` usable to index arrays of ``like``'s namespace (and device)."""
    return indices if xp is np else xp.as_tensor(indices, dtype=xp.long, device=like.device)


def _check_boxes(center: Array, rotation: Array, extents: Array) -> None:
    if center.shape[-1:] != (3,) or extents.shape != center.shape or rotation.shape != center.shape + (3,):
        raise ValueError(f"boxes: expected centres (..., 3), rotations (..., 3, 3), extents (..., 3), got "
                         f"{tuple(center.shape)}, {tuple(rotation.shape)}, {tuple(extents.shape)}")


def boxes_of(obbs: Sequence[OBB]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (N, 3), rotation matrices (N, 3, 3) and extents (N, 3) of a list of OBBs."""
    if not obbs:
        return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3))
    return (np.stack([o.center for o in obbs]), np.stack([o.matrix for o in obbs]),
            np.stack([o.extents for o in obbs]))


def yaw_rotation(yaw: Array) -> Array:
    """Rotation matrices (..., 3, 3) about +z by ``yaw`` (...,) radians (numpy or torch)."""
    xp = array_namespace(yaw)
    cos, sin = xp.cos(yaw), xp.sin(yaw)
    zero, one = cos * 0, cos * 0 + 1
    return xp.stack([xp.stack([cos, -sin, zero], axis=-1), xp.stack([sin, cos, zero], axis=-1),
                     xp.stack([zero, zero, one], axis=-1)], axis=-2)


def box_corners(center: Array, rotation: Array, extents: Array) -> Array:
    """Corners (..., 8, 3) of boxes in the fixed OBB corner order (numpy or torch)."""
    xp = array_namespace(center, rotation, extents)
    _check_boxes(center, rotation, extents)
    local = _as(xp, CORNER_SIGNS, center) * (extents[..., None, :] / 2)
    return xp.einsum("...ij,...kj->...ki", rotation, local) + center[..., None, :]


# ------------------------------------------------------------------ support (Fig. 6, Eq. 3)


def _top_faces(center: Array, rotation: Array, extents: Array) -> tuple[Array, Array]:
    """Centre (..., 3) and upward unit normal (..., 3) of each box's top face.

    The top face is the face whose outward normal points most upward; which axis that is is a
    discrete choice (no gradient), the face itself is differentiable.
    """
    xp = array_namespace(center, rotation, extents)
    up = rotation[..., 2, :]  # z-components of the box axes
    onehot = _as(xp, np.abs(_numpy(up)).argmax(-1)[..., None] == np.arange(3), center)
    signed = xp.sign(up) * onehot
    normal = (rotation * signed[..., None, :]).sum(axis=-1)
    half = (extents * onehot).sum(axis=-1) / 2
    return center + normal * half[..., None], normal


def support_distance(lower_center: Array, lower_rotation: Array, lower_extents: Array,
                     upper_center: Array, upper_rotation: Array, upper_extents: Array) -> Array:
    """SD (paper Eq. 3) between the top face of each lower box and the bottom of each upper box, (...,).

    The absolute value of the smallest signed distance of the upper box's surface points from
    the plane of the lower box's top face (the minimum over a box is at a corner), metres.
    """
    xp = array_namespace(lower_center, upper_center, lower_rotation, upper_rotation)
    face_center, normal = _top_faces(lower_center, lower_rotation, lower_extents)
    corners = box_corners(upper_center, upper_rotation, upper_extents)
    heights = ((corners - face_center[..., None, :]) * normal[..., None, :]).sum(axis=-1)
    return xp.abs(xp.amin(heights, axis=-1))


def floor_support_distance(center: Array, rotation: Array, extents: Array, floor_z: float) -> Array:
    """SD (...,) between the floor plane z = ``floor_z`` and the bottom of each box, metres."""
    xp = array_namespace(center, rotation, extents)
    lowest = xp.amin(box_corners(center, rotation, extents)[..., 2], axis=-1)
    return xp.abs(lowest - floor_z)


def footprint_contains(points_xy: np.ndarray, center: np.ndarray, rotation: np.ndarray,
                       extents: np.ndarray) -> np.ndarray:
    """(P, B) bool: whether each floor point (P, 2) lies in each box's projection onto the floor.

    Exact for any rotation: the vertical line through the point must meet the box, i.e. the
    intervals of heights z where each local coordinate |x_i(z)| <= e_i / 2 must intersect.
    """
    points_xy = np.asarray(points_xy, dtype=np.float64)
    center, rotation, extents = (np.asarray(a, dtype=np.float64) for a in (center, rotation, extents))
    if points_xy.ndim != 2 or points_xy.shape[1] != 2:
        raise ValueError(f"points_xy: expected (P, 2), got {points_xy.shape}")
    _check_boxes(center, rotation, extents)
    points = np.concatenate([points_xy, np.zeros((len(points_xy), 1))], axis=1)
    offset = points[:, None, :] - center[None, :, :]  # (P, B, 3)
    base = np.einsum("bji,pbj->pbi", rotation, offset)  # local coordinates at z = 0, (P, B, 3)
    slope = np.broadcast_to(rotation[:, 2, :], base.shape)  # d(local)/dz
    half = np.broadcast_to(extents / 2, base.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        low = np.where(np.abs(slope) > 1e-12, np.minimum((-half - base) / slope, (half - base) / slope), -np.inf)
        high = np.where(np.abs(slope) > 1e-12, np.maximum((-half - base) / slope, (half - base) / slope), np.inf)
    flat_ok = np.where(np.abs(slope) > 1e-12, True, np.abs(base) <= half)
    return np.all(flat_ok, axis=-1) & (low.max(axis=-1) <= high.min(axis=-1))


def support_parents(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Support parent of each box (N,) int: the index of the box it stands on, or -1 (the floor).

    Box j supports box i when i's projected centroid lies in j's projection and i's centroid is
    above j's top face; among those the one with the highest top face is the parent.
    """
    center, rotation, extents = (np.asarray(a, dtype=np.float64) for a in (center, rotation, extents))
    _check_boxes(center, rotation, extents)
    if center.ndim != 2:
        raise ValueError(f"center: expected (N, 3), got {center.shape}")
    count = len(center)
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    tops = box_corners(center, rotation, extents)[..., 2].max(axis=-1)
    candidate = footprint_contains(center[:, :2], center, rotation, extents) & (center[:, 2][:, None] > tops[None, :])
    np.fill_diagonal(candidate, False)
    scores = np.where(candidate, tops[None, :], -np.inf)
    return np.where(candidate.any(axis=1), np.argmax(scores, axis=1), -1).astype(np.int64)


def accumulated_support_distance(center: Array, rotation: Array, extents: Array, parents: np.ndarray,
                                 floor_z: float = 0.0) -> Array:
    """d_s (N,) of paper Eq. 3: the SDs summed along each box's support chain down to the floor.

    ``parents`` (N,) from :func:`support_parents` (-1 = floor); numpy or torch boxes.
    """
    xp = array_namespace(center, rotation, extents)
    _check_boxes(center, rotation, extents)
    parents = np.asarray(parents, dtype=np.int64)
    if parents.shape != tuple(center.shape[:1]):
        raise ValueError(f"parents: expected ({center.shape[0]},), got {parents.shape}")
    if len(parents) == 0:
        return center[:, 0] * 0
    on_floor = floor_support_distance(center, rotation, extents, floor_z)
    parent = _index(xp, np.where(parents >= 0, parents, np.arange(len(parents))), center)
    on_parent = support_distance(center[parent], rotation[parent], extents[parent], center, rotation, extents)
    own = xp.where(_as(xp, parents >= 0, center) > 0, on_parent, on_floor)
    return _as(xp, support_chains(parents), center) @ own


def support_chains(parents: np.ndarray) -> np.ndarray:
    """(N, N) chain matrix of support relations: [i, j] = 1 when j is i or stands below i in its chain.

    ``parents`` (N,) int, -1 = floor; ValueError when the relations form a cycle.
    """
    parents = np.asarray(parents, dtype=np.int64)
    count = len(parents)
    chains = np.eye(count)
    current = np.arange(count)
    for _ in range(count):
        current = np.where(current >= 0, parents[np.maximum(current, 0)], -1)
        if not np.any(current >= 0):
            return chains
        rows = np.flatnonzero(current >= 0)
        chains[rows, current[rows]] = 1.0
    raise ValueError("parents: support relations form a cycle")


# ------------------------------------------------------------------ correlation (Eqs. 9-11)


def x_axis_angle(rotation_a: Array, rotation_b: Array) -> Array:
    """Angle (...,) between the rotated x-axes of two rotations (..., 3, 3), radians (Eq. 11)."""
    xp = array_namespace(rotation_a, rotation_b)
    axis_a, axis_b = rotation_a[..., :, 0], rotation_b[..., :, 0]
    axis_a, axis_b = axis_a + axis_b * 0, axis_b + axis_a * 0  # broadcast to a common shape
    cosine = (axis_a * axis_b).sum(axis=-1)
    # atan2 of |a x b| and a . b: accurate near 0 and pi, and differentiable there (arccos is not).
    sine = xp.sqrt((xp.linalg.cross(axis_a, axis_b) ** 2).sum(axis=-1) + 1e-24)
    return xp.arctan2(sine, cosine)


def correlation_ground_truth(center: Array, rotation: Array, extents: Array, parents: np.ndarray | None = None,
                             weights: CorrelationWeights | None = None) -> Array:
    """C_gt (N, N) of paper Eq. 9 over all pairs of boxes; 1 on the diagonal.

    ``parents`` are the support relations (default: :func:`support_parents` of these boxes); a
    pair that is not a (parent, child) pair in either direction has SD = 1.
    """
    xp = array_namespace(center, rotation, extents)
    _check_boxes(center, rotation, extents)
    weights = weights or CorrelationWeights()
    count = center.shape[0]
    if parents is None:
        parents = support_parents(_numpy(center), _numpy(rotation), _numpy(extents))
    parents = np.asarray(parents, dtype=np.int64)
    rows, cols = np.meshgrid(np.arange(count), np.arange(count), indexing="ij")
    child_of = parents[rows] == cols  # row stands on column
    parent_of = parents[cols] == rows
    lower = _index(xp, np.where(parent_of, rows, cols), center)
    upper = _index(xp, np.where(parent_of, cols, rows), center)
    sd = support_distance(center[lower], rotation[lower], extents[lower], center[upper], rotation[upper],
                          extents[upper])
    related = _as(xp, child_of | parent_of, center) > 0
    sd = xp.where(related, sd, sd * 0 + NO_SUPPORT_SD)
    te = xp.sqrt(((center[:, None, :] - center[None, :, :]) ** 2).sum(axis=-1) + 1e-12)
    re = x_axis_angle(rotation[:, None], rotation[None, :]) * (180.0 / math.pi) / 100.0
    correlation = xp.exp(weights.support * sd + weights.translation * te + weights.rotation * re)
    eye = _as(xp, np.eye(count), center) > 0
    return xp.where(eye, correlation * 0 + 1.0, correlation)


# ------------------------------------------------------------------ soft volumetric IoU (Eq. 5)


def _partial_volume(local: Array, half: Array, width: Array) -> Array:
    """Occupancy (..., G) of grid cells: per axis clamp(0.5 + signed distance / width, 0, 1), multiplied."""
    xp = array_namespace(local, half, width)
    inside = half[..., None, :] - xp.abs(local)
    coverage = xp.clip(0.5 + inside / width[..., None, :], 0.0, 1.0)
    return coverage[..., 0] * coverage[..., 1] * coverage[..., 2]


@functools.lru_cache(maxsize=8)
def _grid_fractions(resolution: int) -> np.ndarray:
    """Cell centres (resolution³, 3) of the unit cube's grid (cached: do not modify)."""
    steps = (np.arange(resolution) + 0.5) / resolution
    fractions = np.stack(np.meshgrid(steps, steps, steps, indexing="ij"), -1).reshape(-1, 3)
    return fractions


def soft_intersection_volume(center_a: Array, rotation_a: Array, extents_a: Array, center_b: Array,
                             rotation_b: Array, extents_b: Array, resolution: int = 10) -> Array:
    """Soft intersection volume (...,) of box pairs, m³ (module docstring; numpy or torch).

    The grid (``resolution``³ cell centres) spans the overlap of the two boxes' axis-aligned
    bounds; pairs whose bounds do not overlap get exactly 0.
    """
    xp = array_namespace(center_a, rotation_a, extents_a, center_b, rotation_b, extents_b)
    _check_boxes(center_a, rotation_a, extents_a)
    _check_boxes(center_b, rotation_b, extents_b)
    if resolution < 1:
        raise ValueError(f"resolution: expected >= 1, got {resolution}")
    reach_a = (xp.abs(rotation_a) * (extents_a[..., None, :] / 2)).sum(axis=-1)  # AABB half sizes
    reach_b = (xp.abs(rotation_b) * (extents_b[..., None, :] / 2)).sum(axis=-1)
    low = xp.maximum(center_a - reach_a, center_b - reach_b)
    high = xp.minimum(center_a + reach_a, center_b + reach_b)
    size = xp.clip(high - low, 0.0, None)
    points = low[..., None, :] + _as(xp, _grid_fractions(resolution), center_a) * size[..., None, :]  # (..., G, 3)
    cell = size / resolution
    occupancy = 1.0
    for center, rotation, extents in ((center_a, rotation_a, extents_a), (center_b, rotation_b, extents_b)):
        local = (points - center[..., None, :]) @ rotation  # box-frame coordinates, (..., G, 3)
        width = (xp.abs(rotation) * cell[..., :, None]).sum(axis=-2) + 1e-9  # a cell's extent on each box axis
        occupancy = occupancy * _partial_volume(local, extents / 2, width)
    return occupancy.sum(axis=-1) * (cell[..., 0] * cell[..., 1] * cell[..., 2])


def soft_iou(center_a: Array, rotation_a: Array, extents_a: Array, center_b: Array, rotation_b: Array,
             extents_b: Array, resolution: int = 10) -> Array:
    """Soft volumetric IoU (...,) of box pairs (paper Eq. 5 at 10³; numpy or torch)."""
    intersection = soft_intersection_volume(center_a, rotation_a, extents_a, center_b, rotation_b, extents_b,
                                            resolution)
    volume_a = extents_a[..., 0] * extents_a[..., 1] * extents_a[..., 2]
    volume_b = extents_b[..., 0] * extents_b[..., 1] * extents_b[..., 2]
    return intersection / (volume_a + volume_b - intersection)


def gravity_box_iou(a: OBB, b: OBB) -> float:
    """Exact IoU of two gravity-aligned OBBs: footprint intersection area x height overlap.

    For evaluation; a box that is not gravity-aligned raises ValueError.
    """
    import shapely

    for box in (a, b):
        if abs(box.matrix[2, 2]) < 1 - 1e-6:
            raise ValueError("gravity_box_iou: boxes must be rotated about z only")
    footprints = [shapely.Polygon(box.corners()[:4, :2]) for box in (a, b)]
    bottoms = [box.center[2] - box.extents[2] / 2 for box in (a, b)]
    tops = [box.center[2] + box.extents[2] / 2 for box in (a, b)]
    height = max(0.0, min(tops) - max(bottoms))
    intersection = footprints[0].intersection(footprints[1]).area * height
    union = float(np.prod(a.extents) + np.prod(b.extents)) - intersection
    return float(intersection / union) if union > 0 else 0.0


# ------------------------------------------------------------------ walls (Eq. 7)


@dataclass(frozen=True)
class WallGeometry:
    """Walls as arrays: ends, direction, inward normal (toward the room), height."""

    p0: np.ndarray
    """(M, 2) first ends, metres."""
    p1: np.ndarray
    """(M, 2) second ends, metres."""
    inward: np.ndarray
    """(M, 2) unit normals pointing into the room."""
    height: np.ndarray
    """(M,) heights above the floor, metres."""

    @property
    def direction(self) -> np.ndarray:
        """(M, 2) unit directions p0 -> p1."""
        along = self.p1 - self.p0
        return along / np.linalg.norm(along, axis=1, keepdims=True)

    @property
    def yaw(self) -> np.ndarray:
        """(M,) heading of each wall's direction, radians."""
        return np.arctan2(self.direction[:, 1], self.direction[:, 0])


def point_in_polygon(points_xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(P,) bool: points (P, 2) inside the simple polygon (V, 2) (crossing-number test)."""
    points_xy, polygon = np.asarray(points_xy, dtype=np.float64), np.asarray(polygon, dtype=np.float64)
    if polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3:
        raise ValueError(f"polygon: expected (V >= 3, 2), got {polygon.shape}")
    a, b = polygon, np.roll(polygon, -1, axis=0)
    x, y = points_xy[:, None, 0], points_xy[:, None, 1]
    straddles = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing_x = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return (np.count_nonzero(straddles & (x < crossing_x), axis=1) % 2) == 1


def wall_geometry(p0: np.ndarray, p1: np.ndarray, height: np.ndarray, floor: np.ndarray) -> WallGeometry:
    """Walls (M,) with their inward normals, found by probing the floor polygon (V, 2) beside each wall."""
    p0, p1 = np.asarray(p0, dtype=np.float64).reshape(-1, 2), np.asarray(p1, dtype=np.float64).reshape(-1, 2)
    height = np.asarray(height, dtype=np.float64).reshape(-1)
    if not (len(p0) == len(p1) == len(height)):
        raise ValueError(f"walls: expected matching counts, got {len(p0)}, {len(p1)}, {len(height)}")
    along = p1 - p0
    length = np.linalg.norm(along, axis=1)
    if np.any(length < 1e-6):
        raise ValueError("walls: a wall has zero length")
    left = np.stack([-along[:, 1], along[:, 0]], axis=1) / length[:, None]
    if len(p0) and len(floor) >= 3:
        probe = (p0 + p1) / 2 + 0.02 * left
        left = np.where(point_in_polygon(probe, floor)[:, None], left, -left)
    return WallGeometry(p0=p0, p1=p1, inward=left, height=height)


def wall_orientation_error(rotation: Array, wall_yaw: Array) -> Array:
    """d_w (...,): the smallest turn about z that makes a box's x- or y-axis parallel or
    perpendicular to a wall of heading ``wall_yaw`` (...,), radians in [0, pi/4] (Eq. 7)."""
    xp = array_namespace(rotation, wall_yaw)
    box_yaw = xp.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])
    quarter = math.pi / 2
    return xp.abs(xp.remainder(box_yaw - wall_yaw + quarter / 2, quarter) - quarter / 2)


def wall_clearance(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray, walls: WallGeometry,
                   span_margin_m: float = 0.05) -> np.ndarray:
    """(N, M) signed distance of each box's footprint to each wall, metres (negative: through it).

    The smallest distance along the wall's inward normal of the box's bottom corners that lie
    within the wall's span (+ margin); +inf when no corner lies within the span.
    """
    corners = box_corners(np.asarray(center, dtype=np.float64), np.asarray(rotation, dtype=np.float64),
                          np.asarray(extents, dtype=np.float64))[:, :, :2]  # (N, 8, 2)
    relative = corners[:, None, :, :] - walls.p0[None, :, None, :]  # (N, M, 8, 2)
    length = np.linalg.norm(walls.p1 - walls.p0, axis=1)
    along = np.einsum("nmkc,mc->nmk", relative, walls.direction)
    across = np.einsum("nmkc,mc->nmk", relative, walls.inward)
    within = (along >= -span_margin_m) & (along <= length[None, :, None] + span_margin_m)
    return np.where(within, across, np.inf).min(axis=-1)


def adjacent_walls(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray, walls: WallGeometry,
                   max_distance_m: float = 0.2) -> np.ndarray:
    """(N, M) bool: walls each box is adjacent to, closer than ``max_distance_m`` (paper §4.3: 20 cm)."""
    return wall_clearance(center, rotation, extents, walls) < max_distance_m


def wall_boxes(walls: WallGeometry, floor_z: float, thickness_m: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Walls as boxes (M,) behind their planes (the paper gives the sliced walls a small thickness)."""
    centre_xy = (walls.p0 + walls.p1) / 2 - walls.inward * thickness_m / 2
    centre = np.concatenate([centre_xy, (floor_z + walls.height / 2)[:, None]], axis=1)
    rotation = yaw_rotation(walls.yaw)
    extents = np.stack([np.linalg.norm(walls.p1 - walls.p0, axis=1), np.full(len(walls.height), thickness_m), walls.height], -1)
    return centre, rotation, extents
