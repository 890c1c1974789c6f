"""Solid primitives and the design record of the procedural CAD catalog.

The paper retrieves ShapeNet models aligned by Scan2CAD (§6.1); we have neither, so every model
is built here from a few solid primitives (boxes, rounded slabs, cylinders, rods, ellipsoids,
revolved and extruded profiles) combined with manifold3d booleans. A design is the union of its
parts, so the mesh is one closed 2-manifold whose inside is well defined, which occupancy and
ray-casting depend on. Families build in a *local* frame: floor at z = 0, the object centred on
x = 0, its front toward -y; the builder moves the bounding-box centre to the origin afterwards.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import manifold3d as m3d
import numpy as np

EMBED_M = 0.006
"""How far touching parts overlap (m), so that their union is a single body."""

SEGMENTS_SMALL = 10
"""Circle segments of thin parts (legs, rods, knobs)."""

SEGMENTS = 24
"""Circle segments of mid-sized round parts (columns, bases, shades)."""

SEGMENTS_LARGE = 40
"""Circle segments of large round parts (round table tops, bins, tubs)."""

SYMMETRIES = ("none", "c2", "c4", "inf")
"""Rotational symmetries about z a design may declare."""


@dataclass(frozen=True)
class Design:
    """One built model before canonicalisation: its solid and its rotational symmetry about z."""

    solid: m3d.Manifold
    """Union of the parts, local frame (floor at z = 0, front toward -y), metres."""
    symmetry: str
    """One of SYMMETRIES; must hold about the bounding-box centre."""

    def __post_init__(self) -> None:
        if self.symmetry not in SYMMETRIES:
            raise ValueError(f"symmetry: expected one of {SYMMETRIES}, got {self.symmetry!r}")


class ParamSampler:
    """Draws a design's parameters from a seeded generator and records them by name."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.values: dict[str, float | int | str | bool] = {}

    def uniform(self, name: str, low: float, high: float) -> float:
        """A float in [low, high], rounded to 0.1 mm (or 1e-4 of the unit) for a readable index."""
        value = round(float(self.rng.uniform(low, high)), 4)
        self.values[name] = value
        return value

    def integer(self, name: str, low: int, high: int) -> int:
        """An integer in [low, high] (both included)."""
        value = int(self.rng.integers(low, high + 1))
        self.values[name] = value
        return value

    def choice(self, name: str, options: Sequence[str]) -> str:
        """One of ``options``."""
        value = str(options[int(self.rng.integers(len(options)))])
        self.values[name] = value
        return value

    def flag(self, name: str, probability: float = 0.5) -> bool:
        """True with ``probability``."""
        value = bool(self.rng.uniform() < probability)
        self.values[name] = value
        return value


class Family(NamedTuple):
    """A parametric model family: a name and a function that builds one design from a sampler."""

    name: str
    make: Callable[[ParamSampler], Design]


def block(lo: Sequence[float], hi: Sequence[float]) -> m3d.Manifold:
    """Axis-aligned box between corners ``lo`` and ``hi`` (3 each, m)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"block: expected corners (3,), got {lo.shape} and {hi.shape}")
    if np.any(hi <= lo):
        raise ValueError(f"block: empty box between {lo} and {hi}")
    return m3d.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))


def rounded_block(lo: Sequence[float], hi: Sequence[float], radius: float,
                  segments: int = SEGMENTS) -> m3d.Manifold:
    """Box between ``lo`` and ``hi`` whose vertical edges are rounded with ``radius`` (m)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    radius = min(radius, 0.49 * (hi[0] - lo[0]), 0.49 * (hi[1] - lo[1]))
    posts = [cylinder((x, y), lo[2], hi[2], radius, segments=max(4, segments // 4) * 4)
             for x in (lo[0] + radius, hi[0] - radius) for y in (lo[1] + radius, hi[1] - radius)]
    return m3d.Manifold.batch_hull(posts)


def cushion(lo: Sequence[float], hi: Sequence[float], radius: float) -> m3d.Manifold:
    """Box between ``lo`` and ``hi`` with every edge rounded by ``radius`` (m): an upholstered pad."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    radius = min(radius, 0.49 * float(np.min(hi - lo)))
    corners = [m3d.Manifold.sphere(radius, 12).translate((x, y, z))
               for x in (lo[0] + radius, hi[0] - radius) for y in (lo[1] + radius, hi[1] - radius)
               for z in (lo[2] + radius, hi[2] - radius)]
    return m3d.Manifold.batch_hull(corners)


def cylinder(center_xy: Sequence[float], z0: float, z1: float, radius: float,
             radius_top: float | None = None, segments: int = SEGMENTS) -> m3d.Manifold:
    """Vertical cylinder (or frustum when ``radius_top`` is given) from z0 to z1 at ``center_xy``."""
    if z1 <= z0 or radius <= 0:
        raise ValueError(f"cylinder: expected z1 > z0 and radius > 0, got {z0}, {z1}, {radius}")
    top = radius if radius_top is None else radius_top
    return m3d.Manifold.cylinder(z1 - z0, radius, top, segments).translate(
        (float(center_xy[0]), float(center_xy[1]), z0))


def rod(p0: Sequence[float], p1: Sequence[float], radius: float,
        segments: int = SEGMENTS_SMALL) -> m3d.Manifold:
    """Round bar of ``radius`` (m) from point ``p0`` to ``p1`` (3 each, m), ends flat."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        raise ValueError("rod: p0 and p1 coincide")
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    frame = np.column_stack([x, y, z, p0])
    return m3d.Manifold.cylinder(length, radius, radius, segments).transform(frame)


def polyline_rod(points: Sequence[Sequence[float]], radius: float,
                 segments: int = SEGMENTS_SMALL) -> m3d.Manifold:
    """A bent tube through ``points`` (K, 3): rods between consecutive points, balls at the bends."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
        raise ValueError(f"polyline_rod: expected (K >= 2, 3), got {points.shape}")
    parts = [rod(a, b, radius, segments) for a, b in zip(points[:-1], points[1:], strict=True)]
    parts += [m3d.Manifold.sphere(radius, segments).translate(tuple(p)) for p in points[1:-1]]
    return union(parts)


def ellipsoid(center: Sequence[float], radii: Sequence[float], segments: int = SEGMENTS) -> m3d.Manifold:
    """Ellipsoid with semi-axes ``radii`` (3, m) at ``center``."""
    return m3d.Manifold.sphere(1.0, segments).scale(tuple(float(r) for r in radii)).translate(
        tuple(float(c) for c in center))


def _counter_clockwise(polygon: Sequence[Sequence[float]]) -> np.ndarray:
    polygon = np.asarray(polygon, dtype=np.float64)
    if polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3:
        raise ValueError(f"polygon: expected (K >= 3, 2), got {polygon.shape}")
    x, y = polygon[:, 0], polygon[:, 1]
    signed_area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return polygon if signed_area > 0 else polygon[::-1].copy()


def revolved(profile_rz: Sequence[Sequence[float]], center_xy: Sequence[float] = (0.0, 0.0),
             segments: int = SEGMENTS_LARGE) -> m3d.Manifold:
    """Solid of revolution about a vertical axis at ``center_xy`` of a closed (r, z) profile, r >= 0."""
    profile = _counter_clockwise(profile_rz)
    if np.any(profile[:, 0] < 0):
        raise ValueError("revolved: profile radii must be >= 0")
    solid = m3d.CrossSection([profile]).revolve(segments)
    return solid.translate((float(center_xy[0]), float(center_xy[1]), 0.0))


def prism_z(polygon_xy: Sequence[Sequence[float]], z0: float, z1: float) -> m3d.Manifold:
    """A polygon in the floor plane extruded from z0 to z1."""
    return m3d.CrossSection([_counter_clockwise(polygon_xy)]).extrude(z1 - z0).translate((0, 0, z0))


def prism_x(polygon_yz: Sequence[Sequence[float]], x0: float, x1: float) -> m3d.Manifold:
    """A side profile (polygon in the y-z plane) extruded along x from x0 to x1."""
    solid = m3d.CrossSection([_counter_clockwise(polygon_yz)]).extrude(x1 - x0)
    to_x = np.array([[0.0, 0.0, 1.0, x0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    return solid.transform(to_x)


def prism_y(polygon_xz: Sequence[Sequence[float]], y0: float, y1: float) -> m3d.Manifold:
    """A front profile (polygon in the x-z plane) extruded along y from y0 to y1."""
    solid = m3d.CrossSection([_counter_clockwise(polygon_xz)]).extrude(y1 - y0)
    to_y = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, y1], [0.0, 1.0, 0.0, 0.0]])
    return solid.transform(to_y)


def arc_points(center: Sequence[float], radius: float, start: float, stop: float,
               count: int) -> np.ndarray:
    """``count`` points (count, 2) on a circle arc from angle ``start`` to ``stop`` (rad)."""
    angles = np.linspace(start, stop, count)
    return np.column_stack([center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)])


def union(parts: Sequence[m3d.Manifold]) -> m3d.Manifold:
    """Boolean union of ``parts``."""
    if not parts:
        raise ValueError("union: no parts")
    return m3d.Manifold.batch_boolean(list(parts), m3d.OpType.Add)


def difference(base: m3d.Manifold, cuts: Sequence[m3d.Manifold]) -> m3d.Manifold:
    """``base`` with every solid of ``cuts`` removed."""
    if not cuts:
        return base
    return m3d.Manifold.batch_boolean([base, *cuts], m3d.OpType.Subtract)


def mirrored_x(part: m3d.Manifold) -> list[m3d.Manifold]:
    """``part`` and its mirror image across the plane x = 0."""
    return [part, part.mirror((1.0, 0.0, 0.0))]


def mirrored_xy(part: m3d.Manifold) -> list[m3d.Manifold]:
    """``part`` and its three images under the mirrors x = 0 and y = 0 (four-corner placements)."""
    across_x = mirrored_x(part)
    return across_x + [p.mirror((0.0, 1.0, 0.0)) for p in across_x]


def rotated_copies(part: m3d.Manifold, count: int, phase: float = 0.0) -> list[m3d.Manifold]:
    """``count`` copies of ``part`` rotated about the z axis by ``phase + 2 pi k / count`` (rad)."""
    return [part.rotate((0.0, 0.0, float(np.degrees(phase + 2 * np.pi * k / count))))
            for k in range(count)]


LEG_STYLES = ("square", "round", "tapered")
"""Cross-sections a straight furniture leg may have."""


def leg(style: str, x: float, y: float, z0: float, z1: float, thickness: float) -> m3d.Manifold:
    """A vertical leg of ``style`` (one of LEG_STYLES) at (x, y) from z0 to z1, ``thickness`` wide (m)."""
    half = thickness / 2
    if style == "square":
        return block((x - half, y - half, z0), (x + half, y + half, z1))
    if style == "round":
        return cylinder((x, y), z0, z1, half, segments=SEGMENTS_SMALL + 2)
    if style == "tapered":
        return cylinder((x, y), z0, z1, 0.55 * half, half, segments=SEGMENTS_SMALL + 2)
    raise ValueError(f"leg style: expected one of {LEG_STYLES}, got {style!r}")


def corner_legs(style: str, half_x: float, half_y: float, z0: float, z1: float,
                thickness: float) -> list[m3d.Manifold]:
    """Four legs of ``style`` at (+-half_x, +-half_y), symmetric under both mirrors."""
    return mirrored_xy(leg(style, half_x, half_y, z0, z1, thickness))


SLIVER_VOLUME_M3 = 1e-6
"""Shells smaller than this (1 cm³, below any real part such as a knob) are boolean slivers."""


def single_body(solid: m3d.Manifold) -> m3d.Manifold:
    """``solid`` with internal voids and boolean slivers removed; ValueError unless one body remains.

    Where rounded parts meet, their union can enclose small pockets; each is a separate inward
    shell (negative volume) in the mesh, which would make one object look like several to a
    connected-component test. Near-coincident faces can also leave detached slivers of a few
    triangles. Dropping both changes the shape by less than SLIVER_VOLUME_M3 per shell, or by the
    pockets' volume, which only fills them in.
    """
    shells = solid.decompose()
    bodies = [shell for shell in shells if shell.volume() > SLIVER_VOLUME_M3]
    if len(bodies) != 1:
        raise ValueError(f"expected one body, got {len(bodies)} (of {len(shells)} shells)")
    return bodies[0]


HANDLE_STYLES = ("knob", "bar", "lip")
"""Pulls a drawer or door front may have."""

FRONT_PROUD_M = 0.015
"""How far a drawer or door front stands out of the carcass face (m)."""


def _handle(style: str, x: float, z: float, y_front: float, span: float, vertical: bool) -> m3d.Manifold:
    """A pull on a front whose outer face is at ``y_front``: knob, bar (along x or z) or a lip."""
    if style == "knob":
        return rod((x, y_front + EMBED_M, z), (x, y_front - 0.028, z), 0.012)
    if style == "bar":
        half = min(0.5 * span, 0.1)
        ends = [(x, z - half), (x, z + half)] if vertical else [(x - half, z), (x + half, z)]
        posts = [rod((a, y_front + EMBED_M, b), (a, y_front - 0.035, b), 0.006) for a, b in ends]
        bar = rod((ends[0][0], y_front - 0.03, ends[0][1]), (ends[1][0], y_front - 0.03, ends[1][1]), 0.007)
        return union([*posts, bar])
    if style == "lip":
        half = min(0.4 * span, 0.12)
        if vertical:
            return block((x - 0.01, y_front - 0.02, z - half), (x + 0.01, y_front + EMBED_M, z + half))
        return block((x - half, y_front - 0.02, z - 0.01), (x + half, y_front + EMBED_M, z + 0.01))
    raise ValueError(f"handle style: expected one of {HANDLE_STYLES}, got {style!r}")


def drawer_front(x0: float, x1: float, z0: float, z1: float, y_face: float, handle: str,
                 gap: float = 0.004) -> m3d.Manifold:
    """A drawer front on the carcass face at ``y_face`` (front toward -y) with a centred pull."""
    front = y_face - FRONT_PROUD_M
    panel = block((x0 + gap, front, z0 + gap), (x1 - gap, y_face + EMBED_M, z1 - gap))
    pull_z = z1 - min(0.06, 0.5 * (z1 - z0)) if handle == "lip" else (z0 + z1) / 2
    return union([panel, _handle(handle, (x0 + x1) / 2, pull_z, front, x1 - x0, vertical=False)])


def door_front(x0: float, x1: float, z0: float, z1: float, y_face: float, handle: str,
               hinge_left: bool, gap: float = 0.004) -> m3d.Manifold:
    """A door front on the carcass face at ``y_face`` with a vertical pull by its opening edge."""
    front = y_face - FRONT_PROUD_M
    panel = block((x0 + gap, front, z0 + gap), (x1 - gap, y_face + EMBED_M, z1 - gap))
    pull_x = x1 - 0.04 if hinge_left else x0 + 0.04
    pull_z = min(z1 - 0.1, max(z0 + 0.1, 1.0)) if z1 - z0 > 0.3 else (z0 + z1) / 2
    return union([panel, _handle(handle, pull_x, pull_z, front, z1 - z0, vertical=True)])
