"""Irregular floor polygons for procedural rooms: rectangles, L, T, U and notched rectangles.

Stands in for the ScanNet rooms of the paper's benchmark (§6.1; docs/architecture.md): the layout
estimator (paper §4.1) must recover floors with long perpendicular edges and re-entrant
corners. Each family is built as a bounding rectangle minus axis-aligned cut-outs, scaled to a
target area, turned by a multiple of 90° and validated: every part of the floor must be at least
``min_arm_width_m`` wide (a morphological opening by a square of that side leaves it unchanged)
and the necks between parts as wide, so furniture and a corridor fit everywhere.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from shapely import affinity
from shapely.geometry import Polygon, box
from shapely.geometry.polygon import orient

SHAPE_FAMILIES = ("rectangle", "L", "T", "U", "notched")
"""Floor shape families, in the order seeds cycle through them."""


@dataclass
class RoomShapeConfig:
    """Size limits of generated floors."""

    area_m2: tuple[float, float] = (12.0, 60.0)
    """Floor area range, m² (issue 3: 12-60 m²)."""
    min_arm_width_m: float = 1.8
    """Narrowest part of a floor (an L's arm, a T's stem), metres."""
    aspect_max: float = 1.8
    """Largest ratio of the bounding rectangle's sides."""
    snap_m: float = 0.01
    """Vertices are rounded to this grid, metres."""
    max_tries: int = 200
    """Draws per floor before giving up."""


def _rectangle(rng: np.random.Generator, width: float, depth: float) -> Polygon:
    return box(0, 0, width, depth)


def _l_shape(rng: np.random.Generator, width: float, depth: float) -> Polygon:
    cut_w, cut_d = width * rng.uniform(0.3, 0.55), depth * rng.uniform(0.3, 0.55)
    return box(0, 0, width, depth).difference(box(width - cut_w, depth - cut_d, width, depth))


def _t_shape(rng: np.random.Generator, width: float, depth: float) -> Polygon:
    bar_d = depth * rng.uniform(0.4, 0.6)
    stem_w = width * rng.uniform(0.35, 0.55)
    stem_x = rng.uniform(0.3, 0.7) * (width - stem_w)
    stem_d = depth - bar_d
    return box(0, 0, width, depth).difference(box(0, 0, stem_x, stem_d)).difference(
        box(stem_x + stem_w, 0, width, stem_d))


def _u_shape(rng: np.random.Generator, width: float, depth: float) -> Polygon:
    gap_w, gap_d = width * rng.uniform(0.2, 0.35), depth * rng.uniform(0.3, 0.5)
    gap_x = rng.uniform(0.35, 0.65) * (width - gap_w)
    return box(0, 0, width, depth).difference(box(gap_x, depth - gap_d, gap_x + gap_w, depth))


def _notched(rng: np.random.Generator, width: float, depth: float) -> Polygon:
    """A rectangle with one or two small cut-outs (a column, a chimney breast, a shaft), metres."""
    floor = box(0, 0, width, depth)
    for _ in range(int(rng.integers(1, 3))):
        notch_w, notch_d = rng.uniform(0.5, 1.2), rng.uniform(0.3, 0.8)
        along_top = rng.random() < 0.5
        span = width if along_top else depth
        start = rng.uniform(0.0, span - notch_w)
        if along_top:
            notch = box(start, depth - notch_d, start + notch_w, depth)
        else:
            notch = box(width - notch_d, start, width, start + notch_w)
        floor = floor.difference(notch)
    return floor


_PROPORTIONAL_CUTS = ("L", "T", "U")
"""Families whose cut-outs scale with the room, so the floor is rescaled to the drawn area."""

_BUILDERS: dict[str, Callable[[np.random.Generator, float, float], Polygon]] = {
    "rectangle": _rectangle, "L": _l_shape, "T": _t_shape, "U": _u_shape, "notched": _notched,
}


def arms_wide_enough(floor: Polygon, min_width_m: float) -> bool:
    """True when every point of ``floor`` lies in an axis-aligned square of side ``min_width_m``
    inside it and the floor stays in one piece when eroded by half that side."""
    half = min_width_m / 2
    eroded = floor.buffer(-half, join_style="mitre")
    if eroded.is_empty or eroded.geom_type != "Polygon":
        return False
    opened = eroded.buffer(half, join_style="mitre")
    return floor.difference(opened).area < 1e-6 * floor.area


def floor_polygon(family: str, rng: np.random.Generator, config: RoomShapeConfig | None = None) -> np.ndarray:
    """A counter-clockwise floor polygon (N, 2), metres, of ``family``, lower-left corner at (0, 0)."""
    config = config or RoomShapeConfig()
    if family not in _BUILDERS:
        raise ValueError(f"unknown room shape family {family!r}; known: {', '.join(SHAPE_FAMILIES)}")
    low, high = config.area_m2
    for _ in range(config.max_tries):
        aspect, target = rng.uniform(1.0, config.aspect_max), rng.uniform(low, high)
        width = np.sqrt(target * aspect)
        floor = _BUILDERS[family](rng, width, target / width)
        if family in _PROPORTIONAL_CUTS:
            factor = np.sqrt(target / floor.area)
            floor = affinity.scale(floor, factor, factor, origin=(0, 0))
        floor = affinity.rotate(floor, 90 * int(rng.integers(4)), origin=(0, 0))
        if not isinstance(floor, Polygon):  # a cut that splits the floor in two: draw again
            continue
        vertices = _snapped_vertices(floor, config.snap_m)
        polygon = Polygon(vertices)
        if polygon.is_valid and low <= polygon.area <= high and arms_wide_enough(polygon, config.min_arm_width_m):
            return vertices
    raise RuntimeError(f"no valid {family} floor in {config.max_tries} draws; loosen RoomShapeConfig")


def _snapped_vertices(floor: Polygon, snap_m: float) -> np.ndarray:
    """Counter-clockwise vertices moved to the lower-left origin, snapped, collinear ones dropped."""
    coords = np.asarray(orient(floor.simplify(1e-9), 1.0).exterior.coords)[:-1]
    coords = np.round((coords - coords.min(axis=0)) / snap_m) * snap_m
    keep = []
    for i in range(len(coords)):
        before, here, after = coords[i - 1], coords[i], coords[(i + 1) % len(coords)]
        cross = (here - before)[0] * (after - here)[1] - (here - before)[1] * (after - here)[0]
        if abs(cross) > 1e-9:
            keep.append(here)
    return np.array(keep) + 0.0
