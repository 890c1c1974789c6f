"""Bed families of the procedural CAD catalog.

Platform beds, panel beds with a footboard, four-poster beds with a canopy frame, sleigh beds
with curved ends, bunk beds and beds with a slatted headboard, in single to king mattress sizes
(0.9-1.8 m wide, 2.0-2.1 m long) with pillows. The headboard is at +y, the foot toward -y
(the front), so a bed stands with its back to a wall like every other model. None is symmetric.
Local frame: floor z = 0, centred on x = 0.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from sim.catalog.shapes import (
    EMBED_M,
    Design,
    Family,
    ParamSampler,
    block,
    cushion,
    mirrored_x,
    mirrored_xy,
    prism_x,
    rod,
    union,
)

MATTRESS_WIDTHS_M = {"single": (0.9, 1.0), "double": (1.35, 1.45), "queen": (1.5, 1.6), "king": (1.75, 1.85)}
"""Mattress width ranges by bed size (m)."""


class _Bed:
    """Mattress, frame height and pillows shared by every bed (m)."""

    def __init__(self, p: ParamSampler, sizes: tuple[str, ...] = tuple(MATTRESS_WIDTHS_M)):
        self.size = p.choice("size", sizes)
        self.mattress_w = p.uniform("mattress_width", *MATTRESS_WIDTHS_M[self.size])
        self.mattress_l = p.uniform("mattress_length", 1.95, 2.1)
        self.mattress_t = p.uniform("mattress_thickness", 0.16, 0.28)
        self.frame_z = p.uniform("frame_height", 0.22, 0.38)
        self.rail = p.uniform("rail_thickness", 0.03, 0.06)

    @property
    def width(self) -> float:
        return self.mattress_w + 2 * self.rail

    @property
    def length(self) -> float:
        return self.mattress_l + 2 * self.rail

    def bedding(self, z_base: float, y_head: float) -> list[m3d.Manifold]:
        """Mattress from z_base up and one or two pillows against the head end at ``y_head``."""
        half_w, top = self.mattress_w / 2, z_base + self.mattress_t
        parts = [cushion((-half_w, y_head - self.mattress_l, z_base - EMBED_M), (half_w, y_head, top), 0.05)]
        pillows = 1 if self.mattress_w < 1.2 else 2
        edges = np.linspace(-half_w + 0.05, half_w - 0.05, pillows + 1)
        parts += [cushion((a + 0.02, y_head - 0.45, top - 0.03), (b - 0.02, y_head - 0.05, top + 0.12), 0.05)
                  for a, b in zip(edges[:-1], edges[1:], strict=True)]
        return parts

    def side_rails(self, z0: float, z1: float) -> list[m3d.Manifold]:
        """Two side rails and a foot rail around the mattress."""
        half_w, half_l = self.width / 2, self.length / 2
        side = block((half_w - self.rail, -half_l, z0), (half_w, half_l, z1))
        foot = block((-half_w, -half_l, z0), (half_w, -half_l + self.rail, z1))
        return [*mirrored_x(side), foot]


def platform_bed(p: ParamSampler) -> Design:
    """Low platform bed: a wide plinth-set platform and a low panel headboard."""
    bed = _Bed(p)
    overhang = p.uniform("platform_overhang", 0.03, 0.1)
    bed.frame_z = p.uniform("platform_height", 0.15, 0.28)
    width, length = bed.width + 2 * overhang, bed.length + overhang
    head_h = p.uniform("headboard_height", 0.75, 1.05)
    parts = [block((-width / 2, -length / 2, 0.06), (width / 2, length / 2, bed.frame_z)),
             block((-width / 2 + 0.08, -length / 2 + 0.08, 0.0), (width / 2 - 0.08, length / 2 - 0.08, 0.06 + EMBED_M)),
             block((-width / 2, length / 2 - 0.05, bed.frame_z - EMBED_M), (width / 2, length / 2, head_h))]
    parts += bed.bedding(bed.frame_z, length / 2 - 0.05)
    return Design(union(parts), "none")


def panel_bed(p: ParamSampler) -> Design:
    """Panel bed: corner posts, side rails, a tall headboard and a low footboard panel."""
    bed = _Bed(p)
    head_h, foot_h = p.uniform("headboard_height", 0.9, 1.3), p.uniform("footboard_height", 0.45, 0.7)
    post = p.uniform("post_thickness", 0.05, 0.09)
    half_w, half_l = bed.width / 2, bed.length / 2
    parts = bed.side_rails(bed.frame_z - 0.15, bed.frame_z)
    parts += mirrored_x(block((half_w - post, half_l - post, 0.0), (half_w, half_l, head_h)))
    parts += mirrored_x(block((half_w - post, -half_l, 0.0), (half_w, -half_l + post, foot_h)))
    parts.append(block((-half_w + EMBED_M, half_l - post * 0.7, bed.frame_z - 0.15), (half_w - EMBED_M, half_l - post * 0.3, head_h - 0.05)))
    parts.append(block((-half_w + EMBED_M, -half_l + post * 0.3, bed.frame_z - 0.15), (half_w - EMBED_M, -half_l + post * 0.7, foot_h - 0.05)))
    parts.append(block((-half_w + bed.rail, -half_l + bed.rail, bed.frame_z - 0.1), (half_w - bed.rail, half_l - post * 0.3, bed.frame_z - 0.05)))
    parts += bed.bedding(bed.frame_z - 0.05, half_l - post * 0.7)
    return Design(union(parts), "none")


def four_poster_bed(p: ParamSampler) -> Design:
    """Four-poster bed: tall round posts joined by a canopy frame, a headboard panel between the rear posts."""
    bed = _Bed(p, ("double", "queen", "king"))
    height, post_r = p.uniform("post_height", 1.8, 2.15), p.uniform("post_radius", 0.025, 0.045)
    head_h = p.uniform("headboard_height", 0.9, 1.25)
    half_w, half_l = bed.width / 2 - post_r, bed.length / 2 - post_r
    parts = mirrored_xy(rod((half_w, half_l, 0.0), (half_w, half_l, height), post_r))
    ring = [(half_w, half_l), (-half_w, half_l), (-half_w, -half_l), (half_w, -half_l)]
    parts += [rod((*a, height - 0.03), (*b, height - 0.03), 0.02) for a, b in zip(ring, ring[1:] + ring[:1], strict=True)]
    parts += bed.side_rails(bed.frame_z - 0.14, bed.frame_z)
    parts.append(block((-half_w, half_l - 0.02, bed.frame_z - 0.14), (half_w, half_l + 0.02, head_h)))
    parts.append(block((-half_w, -half_l + bed.rail, bed.frame_z - 0.1), (half_w, half_l, bed.frame_z - 0.05)))
    parts += bed.bedding(bed.frame_z - 0.05, half_l - 0.02)
    return Design(union(parts), "none")


def sleigh_bed(p: ParamSampler) -> Design:
    """Sleigh bed: head and foot boards that curve outward at the top, deep side rails."""
    bed = _Bed(p)
    head_h, foot_h = p.uniform("headboard_height", 0.95, 1.2), p.uniform("footboard_height", 0.5, 0.75)
    scroll = p.uniform("scroll", 0.08, 0.16)
    board = 0.05
    half_w, half_l = bed.width / 2, bed.length / 2 - scroll

    def curved_board(y_inner: float, top: float, outward: float) -> m3d.Manifold:
        ts = np.linspace(0.0, 1.0, 8)
        outer = [(y_inner + outward * (board + scroll * t ** 2), 0.25 * top + 0.75 * top * t) for t in ts]
        inner = [(y_inner + outward * scroll * t ** 2, 0.25 * top + 0.75 * top * t) for t in ts[::-1]]
        return prism_x([(y_inner, 0.0), (y_inner + outward * board, 0.0), *outer, *inner], -half_w, half_w)

    parts = [curved_board(half_l - board, head_h, 1.0), curved_board(-half_l + board, foot_h, -1.0)]
    parts += mirrored_x(block((half_w - bed.rail, -half_l, 0.05), (half_w, half_l, bed.frame_z)))
    parts.append(block((-half_w + bed.rail - EMBED_M, -half_l, bed.frame_z - 0.1), (half_w - bed.rail + EMBED_M, half_l, bed.frame_z - 0.05)))
    parts += bed.bedding(bed.frame_z - 0.05, half_l - 0.01)
    return Design(union(parts), "none")


def bunk_bed(p: ParamSampler) -> Design:
    """Single bunk bed: four square posts, two mattress decks, guard rails on top, a ladder at the foot end."""
    bed = _Bed(p, ("single",))
    height, post = p.uniform("height", 1.55, 1.8), p.uniform("post_thickness", 0.05, 0.08)
    upper_z = p.uniform("upper_deck_height", 1.0, 1.2)
    lower_z = bed.frame_z
    half_w, half_l = bed.width / 2, bed.length / 2
    parts = mirrored_xy(block((half_w - post, half_l - post, 0.0), (half_w, half_l, height)))
    for deck_z in (lower_z, upper_z):
        parts += bed.side_rails(deck_z - 0.12, deck_z)
        parts.append(block((-half_w, half_l - bed.rail, deck_z - 0.12), (half_w, half_l, deck_z)))
        parts.append(block((-half_w + bed.rail, -half_l + bed.rail, deck_z - 0.08), (half_w - bed.rail, half_l - bed.rail, deck_z - 0.05)))
        parts += bed.bedding(deck_z - 0.05, half_l - bed.rail)
    guard_z = upper_z + bed.mattress_t + 0.12
    parts += mirrored_x(block((half_w - bed.rail, -half_l + post, guard_z - 0.05), (half_w, half_l - post, guard_z)))
    parts.append(block((-half_w, half_l - bed.rail, upper_z), (half_w, half_l, height - 0.05)))
    parts.append(block((-half_w, -half_l, upper_z), (half_w, -half_l + bed.rail, height - 0.05)))
    ladder_x = p.choice("ladder_side", ("left", "right"))
    x0 = (half_w - 0.1) * (1 if ladder_x == "right" else -1)
    x1 = x0 - 0.35 * np.sign(x0)
    y_ladder = -half_l - 0.03
    parts += [block((x - 0.02, y_ladder - 0.02, 0.0), (x + 0.02, -half_l + EMBED_M, upper_z + 0.1)) for x in (x0, x1)]
    parts += [rod((x0, y_ladder, z), (x1, y_ladder, z), 0.014) for z in np.linspace(0.3, upper_z - 0.1, 4)]
    return Design(union(parts), "none")


def slatted_headboard_bed(p: ParamSampler) -> Design:
    """Bed on square legs with a headboard of vertical slats between two posts and no footboard."""
    bed = _Bed(p)
    head_h, slats = p.uniform("headboard_height", 0.85, 1.2), p.integer("slats", 5, 12)
    leg_t = p.uniform("leg_thickness", 0.05, 0.08)
    half_w, half_l = bed.width / 2, bed.length / 2
    parts = bed.side_rails(bed.frame_z - 0.16, bed.frame_z)
    parts += mirrored_x(block((half_w - leg_t, -half_l, 0.0), (half_w, -half_l + leg_t, bed.frame_z - 0.1)))
    parts += mirrored_x(block((half_w - leg_t, half_l - leg_t, 0.0), (half_w, half_l, head_h)))
    parts.append(block((-half_w, half_l - leg_t, head_h - 0.08), (half_w, half_l, head_h)))
    parts.append(block((-half_w, half_l - leg_t, bed.frame_z - 0.16), (half_w, half_l, bed.frame_z)))
    for x in np.linspace(-half_w + leg_t, half_w - leg_t, slats + 2)[1:-1]:
        parts.append(block((x - 0.02, half_l - leg_t * 0.7, bed.frame_z - EMBED_M), (x + 0.02, half_l - leg_t * 0.3, head_h - 0.08 + EMBED_M)))
    parts.append(block((-half_w + bed.rail, -half_l + bed.rail, bed.frame_z - 0.1), (half_w - bed.rail, half_l - leg_t, bed.frame_z - 0.05)))
    parts += bed.bedding(bed.frame_z - 0.05, half_l - leg_t)
    return Design(union(parts), "none")


BED_FAMILIES = (
    Family("platform", platform_bed),
    Family("panel", panel_bed),
    Family("four_poster", four_poster_bed),
    Family("sleigh", sleigh_bed),
    Family("bunk", bunk_bed),
    Family("slatted_headboard", slatted_headboard_bed),
)
"""Bed families, in the order variants cycle through them."""
