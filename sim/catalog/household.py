"""Trash bin and plant families of the procedural CAD catalog.

Trash bins: open round waste baskets (inf) and round bins with a domed push lid (inf), square
open bins (c4), rectangular swing-lid bins (c2), and round or rectangular pedal bins, whose
pedal gives them a front (none). Open bins are hollow, so a scan sees into them. Plants: potted
topiary balls on a stem (inf), bushes, snake plants, small trees and cacti (none).
Local frame: floor z = 0, centred on x = 0, front toward -y.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from sim.catalog.shapes import (
    EMBED_M,
    SEGMENTS_LARGE,
    Design,
    Family,
    ParamSampler,
    arc_points,
    block,
    cylinder,
    difference,
    ellipsoid,
    polyline_rod,
    revolved,
    rod,
    rounded_block,
    union,
)


def _hollow_round(bottom_r: float, top_r: float, height: float, wall: float) -> m3d.Manifold:
    """An open, tapered round container with a bead around its rim."""
    profile = [(0.0, 0.0), (bottom_r, 0.0), (top_r, height), (top_r - wall, height), (bottom_r - wall, wall), (0.0, wall)]
    bead = [(top_r - wall, height - 0.02), (top_r + 0.006, height - 0.02), (top_r + 0.006, height), (top_r - wall, height)]
    return union([revolved(profile), revolved(bead)])


def _rounded_square(half_x: float, half_y: float, radius: float) -> np.ndarray:
    """Outline (K, 2) of a rectangle with rounded corners, symmetric under both mirrors."""
    corners = [(half_x - radius, half_y - radius, 0.0), (-half_x + radius, half_y - radius, np.pi / 2),
               (-half_x + radius, -half_y + radius, np.pi), (half_x - radius, -half_y + radius, 1.5 * np.pi)]
    return np.vstack([arc_points((cx, cy), radius, start, start + np.pi / 2, 4) for cx, cy, start in corners])


def _hollow_prism(half_x: float, half_y: float, height: float, taper: float, wall: float, radius: float) -> m3d.Manifold:
    """An open container of rounded-rectangle section that widens by ``taper`` (ratio) toward the top."""
    outer = m3d.CrossSection([_rounded_square(half_x, half_y, radius)]).extrude(height, scale_top=(1 + taper, 1 + taper))
    inner_outline = _rounded_square(half_x - wall, half_y - wall, max(0.004, radius - wall))
    inner = m3d.CrossSection([inner_outline]).extrude(height, scale_top=(1 + taper, 1 + taper)).translate((0.0, 0.0, wall))
    return difference(outer, [inner])


def round_open_bin(p: ParamSampler) -> Design:
    """Open round waste basket, tapered, with a rolled rim (inf)."""
    height, top_r = p.uniform("height", 0.28, 0.5), p.uniform("top_radius", 0.12, 0.2)
    bottom_r = top_r * p.uniform("taper", 0.75, 1.0)
    return Design(_hollow_round(bottom_r, top_r, height, p.uniform("wall", 0.004, 0.01)), "inf")


def round_lid_bin(p: ParamSampler) -> Design:
    """Round bin with a domed push lid that has a round opening at its top (inf)."""
    height, radius = p.uniform("height", 0.5, 0.75), p.uniform("radius", 0.14, 0.2)
    dome_h = radius * p.uniform("dome_ratio", 0.4, 0.7)
    body = _hollow_round(radius, radius, height, 0.008)
    angles = np.linspace(0.0, np.pi / 2, 7)
    outer = [(radius * np.cos(t) + 0.004, height + dome_h * np.sin(t)) for t in angles[:-1]]
    hole_r = radius * 0.35
    inner = [(hole_r, height + dome_h * 0.88), *[((radius - 0.006) * np.cos(t), height - 0.01 + (dome_h - 0.01) * np.sin(t)) for t in angles[-3::-1]]]
    dome = revolved([(radius + 0.004, height - 0.03), *outer, (hole_r + 0.01, height + dome_h * 0.95), (hole_r, height + dome_h * 0.95),
                     *inner, (radius - 0.006, height - 0.03)])
    return Design(union([body, dome]), "inf")


def square_open_bin(p: ParamSampler) -> Design:
    """Open square bin, slightly flared toward the top (c4)."""
    half, height = p.uniform("side", 0.22, 0.34) / 2, p.uniform("height", 0.3, 0.55)
    solid = _hollow_prism(half, half, height, p.uniform("taper", 0.0, 0.15), 0.006, p.uniform("corner_radius", 0.01, 0.05))
    return Design(solid, "c4")


def swing_lid_bin(p: ParamSampler) -> Design:
    """Rectangular bin with a swing-flap hood, symmetric front to back (c2)."""
    half_x, half_y = p.uniform("width", 0.28, 0.4) / 2, p.uniform("depth", 0.22, 0.3) / 2
    height = p.uniform("height", 0.5, 0.7)
    body = _hollow_prism(half_x, half_y, height, 0.0, 0.006, 0.02)
    hood_h = p.uniform("hood_height", 0.08, 0.15)
    hood = m3d.CrossSection([_rounded_square(half_x + 0.005, half_y + 0.005, 0.025)]).extrude(hood_h, scale_top=(0.92, 0.5))
    slot = block((-half_x * 0.7, -half_y * 0.12, height + hood_h * 0.3), (half_x * 0.7, half_y * 0.12, height + hood_h + 0.01))
    flap = block((-half_x * 0.68, -0.004, height + hood_h * 0.2), (half_x * 0.68, 0.004, height + hood_h - 0.005))
    return Design(union([body, difference(hood.translate((0.0, 0.0, height - 0.03)), [slot]), flap]), "c2")


def _pedal(front_y: float, width: float) -> list[m3d.Manifold]:
    """A foot pedal sticking out of the front at the bottom, on two stubs."""
    return [block((-width / 2, front_y - 0.06, 0.015), (width / 2, front_y - 0.03, 0.03)),
            *[block((x - 0.01, front_y - 0.035, 0.015), (x + 0.01, front_y + EMBED_M, 0.03)) for x in (-width / 3, width / 3)]]


def round_pedal_bin(p: ParamSampler) -> Design:
    """Round pedal bin: a closed drum with a lid, a hinge at the back and a pedal at the front."""
    height, radius = p.uniform("height", 0.3, 0.7), p.uniform("radius", 0.12, 0.18)
    parts = [cylinder((0, 0), 0.0, height, radius, segments=SEGMENTS_LARGE),
             cylinder((0, 0), height - EMBED_M, height + 0.025, radius + 0.006, segments=SEGMENTS_LARGE),
             block((-0.04, radius - 0.01, height - 0.04), (0.04, radius + 0.02, height + 0.02))]
    parts += _pedal(-radius + 0.01, radius * 0.6)
    return Design(union(parts), "none")


def rect_pedal_bin(p: ParamSampler) -> Design:
    """Slim rectangular pedal bin with a flat lid and a hinge block at the back."""
    half_x, half_y = p.uniform("width", 0.22, 0.34) / 2, p.uniform("depth", 0.2, 0.32) / 2
    height = p.uniform("height", 0.4, 0.7)
    parts = [rounded_block((-half_x, -half_y, 0.0), (half_x, half_y, height), 0.03),
             rounded_block((-half_x - 0.005, -half_y - 0.005, height - EMBED_M), (half_x + 0.005, half_y + 0.005, height + 0.02), 0.03),
             block((-half_x * 0.6, half_y - 0.01, height - 0.05), (half_x * 0.6, half_y + 0.015, height + 0.015))]
    parts += _pedal(-half_y + 0.01, half_x)
    return Design(union(parts), "none")


TRASH_BIN_FAMILIES = (
    Family("round_open", round_open_bin),
    Family("round_pedal", round_pedal_bin),
    Family("square_open", square_open_bin),
    Family("swing_lid", swing_lid_bin),
    Family("round_dome_lid", round_lid_bin),
    Family("rect_pedal", rect_pedal_bin),
)
"""Trash bin families, in the order variants cycle through them."""


def _pot(p: ParamSampler, radius: tuple[float, float], height: tuple[float, float]) -> tuple[m3d.Manifold, float, float]:
    """A planter with soil just below its rim: (solid, soil height, rim radius)."""
    top_r, pot_h = p.uniform("pot_radius", *radius), p.uniform("pot_height", *height)
    style = p.choice("pot", ("tapered", "cylinder", "bowl"))
    if style == "tapered":
        profile = [(0.0, 0.0), (0.72 * top_r, 0.0), (top_r, pot_h), (0.0, pot_h)]
    elif style == "cylinder":
        profile = [(0.0, 0.0), (top_r, 0.0), (top_r, pot_h), (0.0, pot_h)]
    else:
        profile = [(0.0, 0.0), (0.5 * top_r, 0.0), *[(top_r * np.sin(t), pot_h * (1 - np.cos(t))) for t in np.linspace(0.5, np.pi / 2, 5)], (0.0, pot_h)]
    soil = cylinder((0, 0), pot_h - 0.06, pot_h + 0.01, top_r - 0.015, segments=32)
    rim = revolved([(top_r - 0.012, pot_h - 0.06), (top_r + 0.005, pot_h - 0.06), (top_r + 0.005, pot_h + 0.02), (top_r - 0.012, pot_h + 0.02)])
    planter = difference(union([revolved(profile), rim]), [cylinder((0, 0), pot_h - 0.04, pot_h + 0.1, top_r - 0.012, segments=32)])
    return union([planter, soil]), pot_h, top_r


def topiary(p: ParamSampler) -> Design:
    """Topiary: a clipped ball on a straight stem in a round pot (inf)."""
    pot, soil_z, pot_r = _pot(p, (0.12, 0.22), (0.2, 0.4))
    ball_r, stem_h = p.uniform("ball_radius", 0.18, 0.32), p.uniform("stem_height", 0.3, 0.8)
    centre_z = soil_z + stem_h + ball_r
    parts = [pot, cylinder((0, 0), soil_z - 0.02, centre_z, 0.015, segments=12), ellipsoid((0, 0, centre_z), (ball_r, ball_r, ball_r), 40)]
    return Design(union(parts), "inf")


def bush(p: ParamSampler) -> Design:
    """Leafy bush: a cluster of overlapping foliage blobs over a pot."""
    pot, soil_z, pot_r = _pot(p, (0.14, 0.24), (0.22, 0.4))
    spread, blobs = p.uniform("spread", 0.2, 0.35), p.integer("blobs", 5, 9)
    rng = p.rng
    parts = [pot, ellipsoid((0, 0, soil_z + spread * 0.6), (spread * 0.7, spread * 0.7, spread * 0.7), 16)]
    for _ in range(blobs):
        angle, lift = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 1.3)
        r = rng.uniform(0.45, 0.8) * spread
        offset = rng.uniform(0.3, 0.75) * spread
        parts.append(ellipsoid((offset * np.cos(angle), offset * np.sin(angle), soil_z + lift * spread), (r, r, 0.85 * r), 14))
    return Design(union(parts), "none")


def snake_plant(p: ParamSampler) -> Design:
    """Snake plant: upright sword-shaped leaves fanning out of a pot."""
    pot, soil_z, pot_r = _pot(p, (0.1, 0.18), (0.18, 0.35))
    leaves = p.integer("leaves", 5, 10)
    rng = p.rng
    parts = [pot]
    for index in range(leaves):
        angle = 2 * np.pi * index / leaves + rng.uniform(-0.3, 0.3)
        base_r = rng.uniform(0.0, 0.6) * pot_r
        length = rng.uniform(0.35, 0.8)
        tilt = rng.uniform(0.05, 0.3)
        base = np.array([base_r * np.cos(angle), base_r * np.sin(angle), soil_z - 0.03])
        tip = base + length * np.array([np.sin(tilt) * np.cos(angle), np.sin(tilt) * np.sin(angle), np.cos(tilt)])
        parts.append(rod(base, tip, rng.uniform(0.018, 0.03), 6))
    return Design(union(parts), "none")


def potted_tree(p: ParamSampler) -> Design:
    """Small indoor tree: a trunk that forks into branches carrying foliage clumps, in a large pot."""
    pot, soil_z, pot_r = _pot(p, (0.18, 0.28), (0.3, 0.5))
    height = p.uniform("height", 1.3, 2.0)
    branches = p.integer("branches", 3, 5)
    rng = p.rng
    fork = np.array([0.0, 0.0, soil_z + (height - soil_z) * rng.uniform(0.4, 0.55)])
    parts = [pot, rod((0.0, 0.0, soil_z - 0.03), fork, 0.03)]
    for index in range(branches):
        angle = 2 * np.pi * index / branches + rng.uniform(-0.4, 0.4)
        reach = rng.uniform(0.15, 0.35)
        top_z = fork[2] + rng.uniform(0.25, 0.5) * (height - fork[2])
        end = np.array([reach * np.cos(angle), reach * np.sin(angle), top_z])
        clump = rng.uniform(0.18, 0.28)
        parts += [rod(fork, end, 0.015), ellipsoid(end, (clump, clump, 0.8 * clump), 14)]
    parts.append(ellipsoid((0.0, 0.0, height - 0.2), (0.22, 0.22, 0.2), 14))
    parts.append(rod(fork, (0.0, 0.0, height - 0.2), 0.02))
    return Design(union(parts), "none")


def cactus(p: ParamSampler) -> Design:
    """Columnar cactus with one to three upturned arms, in a pot."""
    pot, soil_z, pot_r = _pot(p, (0.1, 0.18), (0.15, 0.3))
    height, trunk_r = p.uniform("height", 0.5, 1.3), p.uniform("trunk_radius", 0.04, 0.08)
    arms = p.integer("arms", 1, 3)
    rng = p.rng
    top = soil_z + height - trunk_r
    parts = [pot, cylinder((0, 0), soil_z - 0.03, top, trunk_r, segments=12), ellipsoid((0, 0, top), (trunk_r, trunk_r, trunk_r), 12)]
    for index in range(arms):
        angle = 2 * np.pi * index / arms + rng.uniform(-0.5, 0.5)
        out = rng.uniform(0.12, 0.22)
        z0 = soil_z + height * rng.uniform(0.3, 0.55)
        z1 = min(z0 + rng.uniform(0.12, 0.3), top)
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        path = [(0.0, 0.0, z0), tuple(direction * out + [0.0, 0.0, z0]), tuple(direction * out + [0.0, 0.0, z1])]
        parts += [polyline_rod(path, trunk_r * 0.7, 12), ellipsoid(path[-1], (trunk_r * 0.7,) * 3, 12)]
    return Design(union(parts), "none")


PLANT_FAMILIES = (
    Family("topiary", topiary),
    Family("bush", bush),
    Family("snake_plant", snake_plant),
    Family("tree", potted_tree),
    Family("cactus", cactus),
)
"""Plant families, in the order variants cycle through them."""
