"""Classical instance segmentation of an RGB-D frame: the fallback, the ablation and the bar (issue 14).

The paper segments frames with Mask R-CNN; this is the learning-free alternative the trained
network must beat. It is layout removal followed by depth-discontinuity region growing, the
classical pipeline of range-image segmentation (Hoover et al. 1996; Trevor et al. 2013's
organized connected-component segmentation, here with the layout planes known from gravity):

1. Back-project valid depth to world points with K and ``T_world_cam``.
2. Floor: the lowest dense mode of the world z of points whose local surface normal is near
   vertical; points within ``floor_band_m`` above it are dropped.
3. Walls: vertical planes found by RANSAC over horizontal-normal points (a vertical plane is a
   line in x, y, so two points make a hypothesis). A plane is layout only when it holds many
   points and almost nothing lies behind it within its extent, which tells a wall from a cabinet front. Points
   above ``ceiling_height_m`` are dropped too.
4. Instances: connected components of what remains, where 4-neighbours join only when their
   depths differ by less than ``discontinuity`` of the nearer depth; small components go.
5. Category: a size prior. The component's height above the floor and its footprint along the
   principal axes of its x, y points are scored against :data:`TYPICAL_FURNITURE_DIMENSIONS_M` with a
   Gaussian in log-size per dimension, normalised into a distribution over every category.
   One view sees footprints only partly, so sizes below the typical one are penalised less.
   The score is the distribution's maximum, lowered when the instance is cut by the image border.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from common.catalog import CATEGORIES
from common.rpc_messages import SegmentFrame
from services.segmentation.instances import Instances

TYPICAL_FURNITURE_DIMENSIONS_M: dict[str, tuple[float, float, float]] = {
    "chair": (0.90, 0.55, 0.50),
    "table": (0.75, 1.40, 0.85),
    "desk": (0.75, 1.30, 0.65),
    "sofa": (0.85, 2.00, 0.90),
    "bed": (0.60, 2.05, 1.50),
    "cabinet": (1.00, 0.90, 0.50),
    "bookshelf": (1.80, 0.90, 0.32),
    "nightstand": (0.55, 0.50, 0.42),
    "display": (1.15, 0.60, 0.20),
    "lamp": (1.50, 0.40, 0.35),
    "trash_bin": (0.55, 0.35, 0.30),
    "toilet": (0.75, 0.70, 0.40),
    "bathtub": (0.55, 1.65, 0.75),
    "plant": (1.00, 0.45, 0.40),
}
"""Typical furniture dimensions per category: (top height above the floor, long side, short side)
of the footprint, metres. Round figures of common domestic furniture; a display stands on a desk."""


@dataclass
class ClassicalSegmenterConfig:
    """Thresholds of the layout removal, the region growing and the size prior."""

    min_depth_m: float = 0.1
    """Nearer depths are ignored, metres."""
    max_depth_m: float = 5.0
    """Farther depths are ignored, metres (beyond a D435i's reliable indoor range)."""
    normal_tolerance_deg: float = 15.0
    """A surface is horizontal (floor candidate) when its normal is this close to vertical, and vertical
    (wall candidate) when its normal is this close to horizontal, degrees."""
    floor_bin_m: float = 0.02
    """Bin width of the z histogram the floor is found in, metres."""
    floor_min_share: float = 0.15
    """The floor is the lowest z bin (3-bin smoothed) holding at least this share of horizontal points."""
    floor_band_m: float = 0.04
    """Points up to this height above the estimated floor are floor, metres."""
    ceiling_height_m: float = 2.3
    """Points higher than this above the floor are layout (ceiling, wall tops), metres."""
    wall_inlier_m: float = 0.04
    """Largest distance of a wall inlier from its plane, metres."""
    wall_min_fraction: float = 0.05
    """A wall holds at least this fraction of the frame's valid points."""
    wall_max_behind_ratio: float = 0.01
    """At most this many points per wall inlier may lie behind a wall in plan view (seen past it)."""
    wall_span_quantile: float = 0.05
    """A wall's extent along its line is this quantile to its complement of its inliers' positions."""
    wall_span_reach_m: float = 0.5
    """Points this far past either end of a wall's extent count as behind it too (the wall beside a
    cabinet front), metres."""
    wall_span_margin_m: float = 0.1
    """Points this close to an end of the extent do not count (a wall meeting it at a corner), metres."""
    layout_columns: int = 160
    """Columns of the pixel subsample the floor and walls are estimated on (stride = width // this)."""
    max_walls: int = 4
    """Most wall planes removed per frame."""
    ransac_hypotheses: int = 128
    """Plane hypotheses drawn per wall."""
    ransac_points: int = 1000
    """Points (random subsample) each hypothesis is ranked on."""
    wall_checks: int = 8
    """Distinct best-ranked planes checked in full per wall."""
    discontinuity: float = 0.04
    """4-neighbours join when their depths differ by less than this fraction of the nearer one."""
    min_instance_fraction: float = 0.003
    """Smallest instance, as a fraction of the image area (resolution-independent)."""
    size_log_sigma: float = 0.25
    """Spread of each dimension about its typical value in log-size, for sizes above it (and heights)."""
    partial_log_sigma: float = 0.4
    """Spread in log-size below the typical value for sizes one view may see only partly."""
    category_floor: float = 0.02
    """Probability mass spread evenly over all categories, so none has probability 0."""
    truncated_score_factor: float = 0.6
    """Score multiplier of an instance that touches the image border (its size is a lower bound)."""
    seed: int = 0
    """Seed of the RANSAC sampling (frames segment deterministically)."""


def world_points(depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """(H, W, 3) float64 world points of every pixel of ``depth_m`` (H, W) metres along the optical axis."""
    height, width = depth_m.shape
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    camera = np.stack([(u - K[0, 2]) / K[0, 0] * depth_m, (v - K[1, 2]) / K[1, 1] * depth_m, depth_m], axis=-1)
    return camera @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def vertical_normal_component(points: np.ndarray, valid: np.ndarray, step_px: int) -> np.ndarray:
    """(H, W) |n_z| of the local surface normal from central differences ``step_px`` apart; NaN where
    a neighbour is invalid."""
    padded = np.pad(np.where(valid[..., None], points, np.nan), ((step_px, step_px), (step_px, step_px), (0, 0)),
                    constant_values=np.nan)
    height, width = valid.shape
    along_u = padded[step_px:step_px + height, 2 * step_px:] - padded[step_px:step_px + height, :width]
    along_v = padded[2 * step_px:, step_px:step_px + width] - padded[:height, step_px:step_px + width]
    normal = np.cross(along_u, along_v)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(normal[..., 2]) / np.linalg.norm(normal, axis=-1)


def estimate_floor_z(z: np.ndarray, horizontal: np.ndarray, config: ClassicalSegmenterConfig) -> float:
    """World z of the floor: the lowest dense mode of the heights of horizontal points (m).

    ``z`` (M,) heights of the valid points, ``horizontal`` (M,) bool. With no horizontal surface in
    view the lowest valid points (1st percentile) stand in for it.
    """
    heights = z[horizontal]
    if len(heights) == 0:
        return float(np.percentile(z, 1.0))
    bins = max(int(math.ceil((heights.max() - heights.min()) / config.floor_bin_m)), 1)
    counts, edges = np.histogram(heights, bins=bins, range=(heights.min(), heights.min() + bins * config.floor_bin_m))
    smoothed = np.convolve(counts, np.ones(3), mode="same")
    dense = np.flatnonzero(smoothed >= config.floor_min_share * len(heights))
    floor_bin = int(dense[0]) if len(dense) else int(np.argmax(smoothed))
    centre = (edges[floor_bin] + edges[floor_bin + 1]) / 2
    return float(np.median(heights[np.abs(heights - centre) <= 1.5 * config.floor_bin_m]))


def find_wall(points_xy: np.ndarray, candidates: np.ndarray, all_xy: np.ndarray, camera_xy: np.ndarray,
              config: ClassicalSegmenterConfig, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """The best vertical plane ``n . p = d`` (unit ``n`` (2,) in x, y pointing away from the camera) by RANSAC.

    Hypotheses come from pairs of ``candidates`` (K, 2) x, y of horizontal-normal points and are ranked by
    their inliers among a subsample of ``points_xy`` (M, 2), what may still be wall. The best few distinct
    planes (a rejected plane takes its near-duplicates with it) are then checked in full: a wall holds
    ``wall_min_fraction`` of ``all_xy`` (every valid point), and almost nothing lies behind it in plan
    view along its extent, widened by ``wall_span_reach_m`` (so a cabinet front, with the wall behind or
    beside it, is no wall) but not near its ends (so the far wall of an L-shaped room, meeting the line
    of a nearer wall at the corner, does not count against it). None when no hypothesis passes.
    """
    if len(candidates) < 2 or len(points_xy) == 0:
        return None
    pairs = rng.integers(0, len(candidates), (config.ransac_hypotheses, 2))
    direction = candidates[pairs[:, 1]] - candidates[pairs[:, 0]]
    length = np.linalg.norm(direction, axis=1)
    keep = length > 4 * config.wall_inlier_m
    if not keep.any():
        return None
    normal = np.stack([direction[keep, 1], -direction[keep, 0]], axis=1) / length[keep, None]
    offset = np.einsum("hk,hk->h", normal, candidates[pairs[keep, 0]])
    flip = normal @ camera_xy > offset
    normal[flip], offset[flip] = -normal[flip], -offset[flip]
    scored = points_xy[rng.choice(len(points_xy), min(config.ransac_points, len(points_xy)), replace=False)]
    support = (np.abs(scored @ normal.T - offset) <= config.wall_inlier_m).sum(axis=0).astype(np.float64)
    for _ in range(config.wall_checks):
        best = int(np.argmax(support))
        if support[best] < 0:
            return None
        inliers = points_xy[np.abs(points_xy @ normal[best] - offset[best]) <= config.wall_inlier_m]
        if len(inliers) < config.wall_min_fraction * len(all_xy):
            return None
        tangent = np.array([-normal[best, 1], normal[best, 0]])
        span_low, span_high = np.quantile(inliers @ tangent, [config.wall_span_quantile, 1.0 - config.wall_span_quantile])
        along = all_xy @ tangent
        near_end = np.minimum(np.abs(along - span_low), np.abs(along - span_high)) <= config.wall_span_margin_m
        within = (along >= span_low - config.wall_span_reach_m) & (along <= span_high + config.wall_span_reach_m)
        behind = (all_xy @ normal[best] - offset[best] > config.wall_inlier_m) & within & ~near_end
        if behind.sum() <= config.wall_max_behind_ratio * len(inliers):
            return refine_wall(inliers, camera_xy)
        same_plane = (normal @ normal[best] > math.cos(math.radians(config.normal_tolerance_deg))) & (
            np.abs(offset - offset[best]) <= 2 * config.wall_inlier_m)
        support[same_plane] = -1.0
    return None


def refine_wall(inliers: np.ndarray, camera_xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares line ``n . p = d`` through a wall's ``inliers`` (M, 2), ``n`` away from the camera."""
    centre = inliers.mean(axis=0)
    _, _, axes = np.linalg.svd(inliers - centre, full_matrices=False)
    normal = axes[-1]
    offset = float(normal @ centre)
    if normal @ camera_xy > offset:
        normal, offset = -normal, -offset
    return normal, offset


def layout_mask(points: np.ndarray, valid: np.ndarray, camera_position: np.ndarray,
                config: ClassicalSegmenterConfig) -> tuple[np.ndarray, float]:
    """(H, W) bool of floor, wall and above-ceiling pixels among ``valid``, and the floor's world z (m).

    The floor and walls are estimated on a pixel subsample of about ``layout_columns`` columns (the
    planes need coverage, not density), then applied to every pixel.
    """
    stride = max(1, valid.shape[1] // config.layout_columns)
    if valid[::stride, ::stride].sum() < 3:
        stride = 1
    sample_valid = valid[::stride, ::stride]
    vertical = vertical_normal_component(points[::stride, ::stride], sample_valid, step_px=1)[sample_valid]
    sample = points[::stride, ::stride][sample_valid].astype(np.float32)
    z, xy = sample[:, 2], sample[:, :2]
    floor_z = estimate_floor_z(z, vertical >= math.cos(math.radians(config.normal_tolerance_deg)), config)
    layout = (z <= floor_z + config.floor_band_m) | (z > floor_z + config.ceiling_height_m)
    upright = vertical <= math.sin(math.radians(config.normal_tolerance_deg))
    height_above_floor = points[..., 2] - floor_z
    pixels = valid & ((height_above_floor <= config.floor_band_m) | (height_above_floor > config.ceiling_height_m))
    rng = np.random.default_rng(config.seed)
    for _ in range(config.max_walls):
        wall = find_wall(xy[~layout], xy[~layout & upright], xy, camera_position[:2].astype(np.float32), config, rng)
        if wall is None:
            break
        normal, offset = wall
        layout |= np.abs(xy @ normal - offset) <= config.wall_inlier_m
        pixels |= valid & (np.abs(points[..., :2] @ normal - offset) <= config.wall_inlier_m)
    return pixels, floor_z


def label_components(depth_m: np.ndarray, foreground: np.ndarray, discontinuity: float) -> np.ndarray:
    """(H, W) int32 connected components of ``foreground`` (0 = background, 1..N) where 4-neighbours
    join only when their depths differ by less than ``discontinuity`` times the nearer depth."""
    height, width = foreground.shape
    index = np.arange(height * width).reshape(height, width)
    edges = []
    for first, second in (((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
                          ((slice(0, -1), slice(None)), (slice(1, None), slice(None)))):
        joined = foreground[first] & foreground[second] & (
            np.abs(depth_m[first] - depth_m[second]) < discontinuity * np.minimum(depth_m[first], depth_m[second]))
        edges.append((index[first][joined], index[second][joined]))
    rows = np.concatenate([pixel for pixel, _ in edges])
    cols = np.concatenate([neighbour for _, neighbour in edges])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(height * width, height * width))
    _, component = connected_components(graph, directed=False)
    labels = np.zeros(height * width, np.int32)
    _, labels[foreground.ravel()] = np.unique(component[foreground.ravel()], return_inverse=True)
    labels[foreground.ravel()] += 1
    return labels.reshape(height, width)


def keep_large(labels: np.ndarray, min_pixels: int) -> np.ndarray:
    """``labels`` with components under ``min_pixels`` set to 0 and the rest renumbered 1..N by size, largest first."""
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    order = np.argsort(-counts, kind="stable")
    kept = order[counts[order] >= min_pixels]
    renumber = np.zeros(len(counts), np.int32)
    renumber[kept] = np.arange(1, len(kept) + 1)
    return renumber[labels]


def instance_extents(points: np.ndarray, floor_z: float) -> np.ndarray:
    """(3,) top height above the floor and the long and short footprint sides of ``points`` (M, 3), metres.

    Robust extents: the 98th height percentile, and the 2nd-98th percentile span along the principal
    axes of the x, y points.
    """
    top = np.percentile(points[:, 2], 98.0) - floor_z
    footprint = points[:, :2] - points[:, :2].mean(axis=0)
    _, _, axes = np.linalg.svd(footprint, full_matrices=False)
    low, high = np.percentile(footprint @ axes.T, [2.0, 98.0], axis=0)
    spans = high - low
    if len(spans) < 2:
        spans = np.append(spans, 0.0)
    return np.array([top, spans.max(), spans.min()])


def category_distribution(extents_m: np.ndarray, height_is_partial: bool,
                          config: ClassicalSegmenterConfig) -> np.ndarray:
    """(len(CATEGORIES),) float32 distribution from the size prior of ``extents_m`` (top height, long, short).

    Gaussian in log-size per dimension about :data:`TYPICAL_FURNITURE_DIMENSIONS_M`; below the typical
    size the footprint (and the height of an instance cut at the image top) gets the wider
    ``partial_log_sigma``. Softmax of the log-likelihoods, mixed with ``category_floor`` of uniform mass.
    """
    typical = np.log([TYPICAL_FURNITURE_DIMENSIONS_M[category] for category in CATEGORIES])
    residual = np.log(np.maximum(extents_m, 0.02)) - typical
    partial = np.array([height_is_partial, True, True])
    sigma = np.where((residual < 0) & partial, config.partial_log_sigma, config.size_log_sigma)
    log_likelihood = -0.5 * ((residual / sigma) ** 2).sum(axis=1)
    softmax = np.exp(log_likelihood - log_likelihood.max())
    softmax /= softmax.sum()
    return ((1.0 - config.category_floor) * softmax + config.category_floor / len(CATEGORIES)).astype(np.float32)


def touches_border(labels: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(count,) bool each: whether label 1..count reaches any image border, and the top border."""
    top = np.zeros(count + 1, bool)
    top[labels[0]] = True
    border = top.copy()
    for edge in (labels[-1], labels[:, 0], labels[:, -1]):
        border[edge] = True
    return border[1:], top[1:]


class ClassicalSegmenter:
    """Layout removal + depth-discontinuity components + size prior (see the module docstring)."""

    def __init__(self, config: ClassicalSegmenterConfig | None = None) -> None:
        self.config = config or ClassicalSegmenterConfig()

    def segment(self, frame: SegmentFrame) -> Instances:
        """The frame's instances, at its resolution; empty when no depth is valid."""
        config = self.config
        depth_m = frame.depth.astype(np.float64) * frame.depth_scale
        height, width = depth_m.shape
        valid = (frame.depth > 0) & (depth_m >= config.min_depth_m) & (depth_m <= config.max_depth_m)
        if valid.sum() < 3:
            return Instances.empty(height, width)
        T_world_cam = np.asarray(frame.T_world_cam, np.float64)
        points = world_points(depth_m, np.asarray(frame.K, np.float64), T_world_cam)
        layout, floor_z = layout_mask(points, valid, T_world_cam[:3, 3], config)
        components = label_components(depth_m, valid & ~layout, config.discontinuity)
        labels = keep_large(components, max(1, int(round(config.min_instance_fraction * height * width))))
        count = int(labels.max())
        if count == 0:
            return Instances.empty(height, width)
        border, top = touches_border(labels, count)
        order = np.argsort(labels.ravel(), kind="stable")
        starts = np.searchsorted(labels.ravel()[order], np.arange(1, count + 2))
        flat_points = points.reshape(-1, 3)
        distributions = np.stack([
            category_distribution(instance_extents(flat_points[order[starts[i]:starts[i + 1]]], floor_z), top[i], config)
            for i in range(count)])
        scores = distributions.max(axis=1) * np.where(border, config.truncated_score_factor, 1.0)
        return Instances(mask=labels, category_scores=distributions, scores=scores.astype(np.float32))
