"""Object interest points: where a retrieved CAD model and the object's scan disagree (paper §5.1).

For each object, the scan and the placed CAD model (its catalog surface sample mapped to the world
with the placement R·(s ⊙ x) + t, docs/conventions.md) are voxelised on one grid in the model's frame. The
occupancy is binary, so two corresponding cells differ by more than 0.5 exactly when one is
occupied and the other is not. When more than half of the cells occupied by either differ, the
object gets an interest point p = 0.75 p_m + 0.25 p_s, with p_m the CAD point farthest from the
scan and p_s the scan point closest to p_m: a view there sees what the scan misses while still
overlapping the part already scanned. (A complete scan differs in ~0-15 % of the cells, one view
of a box-like object from the front and above in ~60-80 %, half of it in ~50 %.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from common.geometry import quat_to_matrix
from common.messages import PlacedObject


@dataclass
class ObjectPointConfig:
    """Object interest points."""

    voxel_m: float = 0.1
    """Side of the occupancy cells compared, metres."""
    cell_difference: float = 0.5
    """Two cells differ when their occupancies differ by more than this (paper §5.1)."""
    differing_fraction: float = 0.5
    """An object point is made when more than this fraction of the cells differ (paper §5.1)."""
    model_weight: float = 0.75
    """Weight of p_m in p = w p_m + (1 - w) p_s (paper §5.1)."""
    cad_samples: int = 4096
    """Surface points sampled on the CAD model (dense enough to fill its surface cells)."""
    min_scan_points: int = 10
    """Objects with fewer scan points are skipped (nothing to compare)."""
    farthest_candidates: int = 512
    """At most this many model points are searched for p_m (the farthest from the scan)."""


def placed_points(canonical: np.ndarray, placed: PlacedObject) -> np.ndarray:
    """World points (N, 3) of canonical model points (N, 3) under the object's placement."""
    canonical = np.asarray(canonical, dtype=np.float64)
    if canonical.ndim != 2 or canonical.shape[1] != 3:
        raise ValueError(f"canonical: expected (N, 3), got {canonical.shape}")
    rotation = quat_to_matrix(placed.rotation)
    return (canonical * placed.scale) @ rotation.T + placed.translation


def _occupancy(scan_local: np.ndarray, model_local: np.ndarray, voxel_m: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Binary occupancy grids of scan and model on one grid, and each model point's cell (M, 3)."""
    low = np.minimum(scan_local.min(axis=0), model_local.min(axis=0))
    scan_cells = np.floor((scan_local - low) / voxel_m).astype(np.int64)
    model_cells = np.floor((model_local - low) / voxel_m).astype(np.int64)
    shape = tuple(np.maximum(scan_cells.max(axis=0), model_cells.max(axis=0)) + 1)
    scan = np.zeros(shape, dtype=np.float32)
    model = np.zeros(shape, dtype=np.float32)
    scan[tuple(scan_cells.T)] = 1.0
    model[tuple(model_cells.T)] = 1.0
    return scan, model, model_cells


def _differing(scan: np.ndarray, model: np.ndarray, config: ObjectPointConfig) -> float:
    union = (scan > 0) | (model > 0)
    return float((np.abs(scan - model) > config.cell_difference)[union].sum() / union.sum())


def differing_fraction(scan_local: np.ndarray, model_local: np.ndarray, config: ObjectPointConfig) -> float:
    """Fraction of the cells occupied by the scan or the model (both (N, 3), one frame) whose
    binary occupancies differ by more than ``cell_difference``."""
    if len(scan_local) == 0 or len(model_local) == 0:
        return 1.0
    scan, model, _ = _occupancy(scan_local, model_local, config.voxel_m)
    return _differing(scan, model, config)


def object_point(scan: np.ndarray, model: np.ndarray, frame_rotation: np.ndarray, frame_origin: np.ndarray,
                 config: ObjectPointConfig) -> np.ndarray | None:
    """The interest point (3,) of one object, or None when its scan and model agree.

    ``scan`` (N, 3) and ``model`` (M, 3) are world points; the comparison grid is aligned with
    the model's frame (rotation (3, 3), origin (3,)). p_m is searched among the model points in
    cells the scan leaves empty (evenly thinned to ``farthest_candidates``).
    """
    scan, model = np.asarray(scan, dtype=np.float64), np.asarray(model, dtype=np.float64)
    for name, points in (("scan", scan), ("model", model)):
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"{name}: expected non-empty (N, 3), got {points.shape}")
    scan_grid, model_grid, model_cells = _occupancy((scan - frame_origin) @ frame_rotation,
                                                    (model - frame_origin) @ frame_rotation, config.voxel_m)
    if _differing(scan_grid, model_grid, config) <= config.differing_fraction:
        return None
    unexplained = model[scan_grid[tuple(model_cells.T)] == 0]
    if len(unexplained) == 0:
        unexplained = model
    unexplained = unexplained[::max(1, -(-len(unexplained) // config.farthest_candidates))]
    scan_tree = cKDTree(scan)
    distance, _ = scan_tree.query(unexplained, k=1)
    farthest = unexplained[int(np.argmax(distance))]
    _, closest = scan_tree.query(farthest, k=1)
    return config.model_weight * farthest + (1 - config.model_weight) * scan[int(closest)]


def object_points(scans: dict[int, np.ndarray], placed: list[PlacedObject],
                  surface_samples: Callable[[str], np.ndarray | None], config: ObjectPointConfig,
                  cache: dict | None = None) -> np.ndarray:
    """Interest points (M, 3) of every placed object whose scan (by object id) disagrees with it.

    ``surface_samples(cad_id)`` gives canonical surface points (N, 3) of a catalog model, or None
    for a model it does not hold (that object is skipped). ``cache`` (updated in place) remembers
    each object's answer for its scan and placement, so unchanged objects cost nothing next time.
    """
    points = []
    kept = {}
    for item in placed:
        scan = scans.get(item.id)
        if scan is None or len(scan) < config.min_scan_points or not item.cad_id:
            continue
        key = (item.id, item.cad_id, np.asarray(item.translation).tobytes(), np.asarray(item.rotation).tobytes(),
               np.asarray(item.scale).tobytes(), hash(np.ascontiguousarray(scan).tobytes()))
        if cache is not None and key in cache:
            point = cache[key]
        else:
            canonical = surface_samples(item.cad_id)
            if canonical is None:
                continue
            point = object_point(scan, placed_points(canonical, item), quat_to_matrix(item.rotation),
                                 np.asarray(item.translation), config)
        kept[key] = point
        if point is not None:
            points.append(point)
    if cache is not None:
        cache.clear()
        cache.update(kept)
    return np.array(points, dtype=np.float64).reshape(-1, 3)
