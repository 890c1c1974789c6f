"""Toilet and bathtub families of the procedural CAD catalog.

Toilets: close-coupled (tank on the bowl), wall-hung on a concealed cistern box, back-to-wall
pans in front of a cistern unit, one-piece, and high-cistern toilets. The bowl is an elliptical
solid of revolution with its basin hollowed out, so a scan sees into it; the bowl points to -y.
Bathtubs (long axis along x, 1.0-1.9 m): alcove tubs with a spout, freestanding ovals, clawfoot
roll-tops (double-ended c2, slipper none), corner tubs, drop-in tubs in a deck with a step, and
deep soaking tubs. Freestanding, double-ended tubs are c2; anything with a spout or step is none.
Local frame: floor z = 0, centred on x = 0, front toward -y.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from sim.catalog.shapes import (
    EMBED_M,
    Design,
    Family,
    ParamSampler,
    arc_points,
    block,
    cushion,
    cylinder,
    difference,
    ellipsoid,
    mirrored_xy,
    prism_z,
    revolved,
    rod,
    rounded_block,
    union,
)


class _Bowl:
    """An elliptical toilet bowl: half-width ``a`` along x, half-length ``b`` along y, rim height (m)."""

    def __init__(self, p: ParamSampler, centre_y: float = 0.0):
        self.a = p.uniform("bowl_half_width", 0.17, 0.2)
        self.b = p.uniform("bowl_half_length", 0.23, 0.29)
        self.rim_z = p.uniform("rim_height", 0.38, 0.43)
        self.centre_y = centre_y

    @property
    def front_y(self) -> float:
        return self.centre_y - self.b

    def _elliptic(self, solid: m3d.Manifold) -> m3d.Manifold:
        return solid.scale((1.0, self.b / self.a, 1.0)).translate((0.0, self.centre_y, 0.0))

    def shell(self, bottom_z: float = 0.0, pedestal: bool = True) -> m3d.Manifold:
        """The bowl's outer solid: a narrow pedestal flaring to the rim, or a hung bowl from ``bottom_z``."""
        a, rim = self.a, self.rim_z
        if pedestal:
            profile = [(0.0, 0.0), (0.55 * a, 0.0), (0.5 * a, 0.12), (0.85 * a, 0.28), (a, rim), (0.0, rim)]
        else:
            profile = [(0.0, bottom_z), (0.6 * a, bottom_z), (0.9 * a, bottom_z + 0.1), (a, rim), (0.0, rim)]
        return self._elliptic(revolved(profile, segments=32))

    def basin(self) -> m3d.Manifold:
        """The hollow of the bowl, to be cut from its shell."""
        return ellipsoid((0.0, self.centre_y - 0.02, self.rim_z), (0.78 * self.a, 0.78 * self.b, 0.2), 24)

    def seat(self, lid: str) -> list[m3d.Manifold]:
        """Seat ring on the rim and a closed lid, a raised lid (against the rear), or none."""
        ring = difference(cylinder((0, 0), self.rim_z - EMBED_M, self.rim_z + 0.022, self.a + 0.01, segments=32),
                          [cylinder((0, 0), self.rim_z - 0.1, self.rim_z + 0.1, 0.72 * self.a, segments=32)])
        parts = [self._elliptic(ring)]
        if lid == "closed":
            parts.append(self._elliptic(cylinder((0, 0), self.rim_z + 0.02, self.rim_z + 0.04, self.a + 0.01, segments=32)))
        elif lid == "raised":
            rear = self.centre_y + self.b
            parts.append(rounded_block((-self.a, rear - 0.04, self.rim_z + 0.01), (self.a, rear - 0.02, self.rim_z + 0.42), 0.08))
        return parts


def _tank(width: float, y0: float, y1: float, z0: float, z1: float) -> list[m3d.Manifold]:
    """A cistern with an overhanging lid and a flush button."""
    return [rounded_block((-width / 2, y0, z0), (width / 2, y1, z1), 0.03),
            rounded_block((-width / 2 - 0.01, y0 - 0.01, z1 - EMBED_M), (width / 2 + 0.01, y1 + 0.01, z1 + 0.025), 0.03),
            cylinder((0.0, (y0 + y1) / 2), z1 + 0.02, z1 + 0.035, 0.025, segments=16)]


def close_coupled_toilet(p: ParamSampler) -> Design:
    """Floor-standing pan with its cistern sitting on the rear of the bowl."""
    bowl = _Bowl(p)
    tank_w, tank_d, tank_h = p.uniform("tank_width", 0.34, 0.46), p.uniform("tank_depth", 0.15, 0.22), p.uniform("tank_height", 0.3, 0.4)
    y0 = bowl.centre_y + 0.7 * bowl.b
    parts = [difference(bowl.shell(), [bowl.basin()])]
    parts.append(block((-0.12, bowl.centre_y + 0.3 * bowl.b, 0.0), (0.12, y0 + 0.1, bowl.rim_z - 0.05)))
    parts += bowl.seat(p.choice("lid", ("closed", "raised", "none")))
    parts += _tank(tank_w, y0, y0 + tank_d, bowl.rim_z - 0.02, bowl.rim_z + tank_h)
    return Design(union(parts), "none")


def wall_hung_toilet(p: ParamSampler) -> Design:
    """Wall-hung bowl cantilevered from a concealed-cistern box that reaches the floor, with a flush plate."""
    bowl = _Bowl(p)
    box_w, box_d, box_h = p.uniform("box_width", 0.45, 0.6), p.uniform("box_depth", 0.14, 0.24), p.uniform("box_height", 0.95, 1.15)
    rear = bowl.centre_y + bowl.b + 0.02
    bottom = bowl.rim_z - p.uniform("bowl_depth", 0.2, 0.26)
    parts = [difference(union([bowl.shell(bottom, pedestal=False),
                               rounded_block((-0.8 * bowl.a, bowl.centre_y, bottom + 0.03), (0.8 * bowl.a, rear + EMBED_M, bowl.rim_z), 0.05)]),
                        [bowl.basin()])]
    parts += bowl.seat(p.choice("lid", ("closed", "raised", "none")))
    parts.append(block((-box_w / 2, rear, 0.0), (box_w / 2, rear + box_d, box_h)))
    plate_z = box_h - 0.2
    parts.append(rounded_block((-0.12, rear - 0.012, plate_z - 0.08), (0.12, rear + EMBED_M, plate_z + 0.08), 0.01))
    return Design(union(parts), "none")


def back_to_wall_toilet(p: ParamSampler) -> Design:
    """Back-to-wall pan: a bowl whose skirted base runs back into a vanity unit hiding the cistern."""
    bowl = _Bowl(p)
    unit_w, unit_d, unit_h = p.uniform("unit_width", 0.5, 0.65), p.uniform("unit_depth", 0.2, 0.3), p.uniform("unit_height", 0.8, 0.95)
    rear = bowl.centre_y + bowl.b
    skirt = rounded_block((-0.8 * bowl.a, bowl.centre_y - 0.4 * bowl.b, 0.0), (0.8 * bowl.a, rear + EMBED_M, bowl.rim_z - 0.02), 0.06)
    body = m3d.Manifold.batch_hull([bowl.shell(), skirt])
    parts = [difference(body, [bowl.basin()])] + bowl.seat(p.choice("lid", ("closed", "none")))
    parts.append(block((-unit_w / 2, rear, 0.0), (unit_w / 2, rear + unit_d, unit_h)))
    parts.append(cylinder((0.12, rear + unit_d / 2), unit_h - EMBED_M, unit_h + 0.012, 0.025, segments=16))
    return Design(union(parts), "none")


def one_piece_toilet(p: ParamSampler) -> Design:
    """One-piece toilet: a bowl moulded into one smooth hull with its base, and a low cistern on the rear."""
    bowl = _Bowl(p)
    tank_w, tank_h = p.uniform("tank_width", 0.36, 0.44), p.uniform("tank_height", 0.18, 0.28)
    y0, y1 = bowl.centre_y + 0.8 * bowl.b, bowl.centre_y + bowl.b + p.uniform("tank_overhang", 0.08, 0.16)
    base = rounded_block((-tank_w / 2, bowl.centre_y, 0.0), (tank_w / 2, y1, bowl.rim_z), 0.06)
    body = m3d.Manifold.batch_hull([bowl.shell(), base])
    tank = rounded_block((-tank_w / 2, y0, bowl.rim_z - 0.05), (tank_w / 2, y1, bowl.rim_z + tank_h), 0.06)
    parts = [difference(body, [bowl.basin()]), tank] + bowl.seat(p.choice("lid", ("closed", "none")))
    parts.append(cylinder((0.0, (y0 + y1) / 2 + 0.03), bowl.rim_z + tank_h - EMBED_M, bowl.rim_z + tank_h + 0.015, 0.025, segments=16))
    return Design(union(parts), "none")


def high_cistern_toilet(p: ParamSampler) -> Design:
    """Victorian high-cistern toilet: a pedestal pan fed by a flush pipe from a cistern high on the wall."""
    bowl = _Bowl(p)
    tank_z, tank_w = p.uniform("cistern_height", 1.75, 2.0), p.uniform("cistern_width", 0.4, 0.5)
    rear = bowl.centre_y + bowl.b
    parts = [difference(bowl.shell(), [bowl.basin()])] + bowl.seat(p.choice("lid", ("closed", "raised")))
    parts.append(block((-0.1, bowl.centre_y + 0.3 * bowl.b, bowl.rim_z - 0.12), (0.1, rear + 0.04, bowl.rim_z - 0.02)))
    parts.append(rod((0.0, rear + 0.02, bowl.rim_z - 0.08), (0.0, rear + 0.02, tank_z + 0.02), 0.02))
    parts.append(rounded_block((-tank_w / 2, rear - 0.06, tank_z), (tank_w / 2, rear + 0.12, tank_z + 0.25), 0.03))
    return Design(union(parts), "none")


TOILET_FAMILIES = (
    Family("close_coupled", close_coupled_toilet),
    Family("wall_hung", wall_hung_toilet),
    Family("back_to_wall", back_to_wall_toilet),
    Family("one_piece", one_piece_toilet),
    Family("high_cistern", high_cistern_toilet),
)
"""Toilet families, in the order variants cycle through them."""


def _tub_size(p: ParamSampler, length: tuple[float, float] = (1.5, 1.8), width: tuple[float, float] = (0.7, 0.85),
              height: tuple[float, float] = (0.5, 0.6)) -> tuple[float, float, float]:
    return p.uniform("length", *length), p.uniform("width", *width), p.uniform("height", *height)


def _basin_cut(x0: float, x1: float, y0: float, y1: float, floor_z: float, radius: float) -> m3d.Manifold:
    """A rounded basin hollow from ``floor_z`` up through the rim."""
    return cushion((x0, y0, floor_z), (x1, y1, floor_z + 2.0), radius)


def _spout(x: float, y: float, rim_z: float) -> list[m3d.Manifold]:
    """A bath spout reaching over the rim toward -x, and two valve knobs beside it."""
    direction = -np.sign(x) if x != 0 else -1.0
    return [rod((x, y, rim_z - EMBED_M), (x, y, rim_z + 0.1), 0.018),
            rod((x, y, rim_z + 0.09), (x + direction * 0.16, y, rim_z + 0.09), 0.016),
            *[cylinder((x, y + dy), rim_z - EMBED_M, rim_z + 0.05, 0.025, segments=12) for dy in (-0.1, 0.1)]]


def alcove_bathtub(p: ParamSampler) -> Design:
    """Alcove tub: a rectangular shell with a front apron, a basin toward the drain end, a spout on the rim."""
    length, width, height = _tub_size(p)
    end_rim, side_rim = p.uniform("end_rim", 0.1, 0.16), p.uniform("side_rim", 0.06, 0.1)
    drain = 1.0 if p.choice("drain_end", ("left", "right")) == "right" else -1.0
    outer = block((-length / 2, -width / 2, 0.0), (length / 2, width / 2, height))
    basin = _basin_cut(-length / 2 + end_rim, length / 2 - end_rim, -width / 2 + side_rim, width / 2 - side_rim, 0.08,
                       p.uniform("basin_radius", 0.08, 0.16))
    parts = [difference(outer, [basin])] + _spout(drain * (length / 2 - end_rim / 2), 0.0, height)
    return Design(union(parts), "none")


def _oval_tub(length: float, width: float, height: float, flare: float, wall: float, z0: float = 0.0) -> m3d.Manifold:
    """A hollow oval tub: a flared solid of revolution squashed to ``width``, from z0 to z0 + height."""
    r_top = length / 2
    r_bottom = r_top * (1 - flare)
    outer = [(0.0, z0), (r_bottom, z0), (r_top - 0.02, z0 + height - 0.03), (r_top, z0 + height), (0.0, z0 + height)]
    inner = [(0.0, z0 + 0.06), (r_bottom - wall, z0 + 0.06), (r_top - wall - 0.02, z0 + height - 0.02),
             (r_top - wall, z0 + height + 0.1), (0.0, z0 + height + 0.1)]
    squash = (1.0, width / length, 1.0)
    return difference(revolved(outer, segments=48).scale(squash), [revolved(inner, segments=48).scale(squash)])


def freestanding_bathtub(p: ParamSampler) -> Design:
    """Freestanding oval tub on a slim plinth, double-ended (c2)."""
    length, width, height = _tub_size(p, (1.5, 1.8), (0.72, 0.85), (0.55, 0.65))
    flare = p.uniform("flare", 0.08, 0.2)
    plinth_h = p.uniform("plinth_height", 0.02, 0.06)
    squash = (1.0, width / length, 1.0)
    plinth = revolved([(0.0, 0.0), (length / 2 * (1 - flare) - 0.05, 0.0), (length / 2 * (1 - flare) - 0.05, plinth_h + EMBED_M),
                       (0.0, plinth_h + EMBED_M)], segments=48).scale(squash)
    tub = _oval_tub(length, width, height - plinth_h, flare, p.uniform("wall", 0.03, 0.06), plinth_h)
    return Design(union([tub, plinth]), "c2")


def clawfoot_bathtub(p: ParamSampler) -> Design:
    """Clawfoot roll-top tub raised on four ball feet; double-ended (c2) or slipper with one high end (none)."""
    length, width, height = _tub_size(p, (1.5, 1.75), (0.7, 0.8), (0.6, 0.75))
    lift = p.uniform("foot_height", 0.1, 0.18)
    tub = _oval_tub(length, width, height - lift, 0.12, 0.04, lift)
    foot = ellipsoid((length / 2 * 0.55, width / 2 * 0.55, lift / 2 + 0.01), (0.04, 0.04, lift / 2 + 0.01 + EMBED_M), 12)
    parts = [tub, *mirrored_xy(foot)]
    if p.flag("slipper", 0.5):
        x = length / 2 - 0.25
        backrest = difference(rounded_block((x, -width / 2 * 0.6, height - 0.15), (length / 2 - 0.04, width / 2 * 0.6, height + 0.12), 0.1),
                              [ellipsoid((x - 0.12, 0.0, height + 0.1), (0.3, width / 2 * 0.5, 0.3), 24)])
        parts.append(backrest)
        return Design(union(parts), "none")
    return Design(union(parts), "c2")


def corner_bathtub(p: ParamSampler) -> Design:
    """Corner tub: square against two walls (+x and +y sides), its free corner (-x, -y) a quarter circle."""
    side, height = p.uniform("side", 1.2, 1.5), p.uniform("height", 0.5, 0.6)
    bow = p.uniform("bow_radius", 0.55, 0.8) * side
    half = side / 2
    plan = np.vstack([[(half, half), (-half, half)], arc_points((-half + bow, -half + bow), bow, np.pi, 1.5 * np.pi, 10),
                      [(half, -half)]])
    basin = ellipsoid((0.06, 0.06, height), (half * 0.65, half * 0.65, height - 0.08), 32)
    parts = [difference(prism_z(plan, 0.0, height), [basin]), *_spout(half - 0.1, half - 0.15, height)]
    return Design(union(parts), "none")


def drop_in_bathtub(p: ParamSampler) -> Design:
    """Drop-in tub set in a tiled deck, with a step along the front."""
    length, width, height = _tub_size(p, (1.5, 1.8), (0.7, 0.85), (0.5, 0.6))
    deck_x, deck_y = p.uniform("deck_margin_x", 0.1, 0.25), p.uniform("deck_margin_y", 0.1, 0.2)
    deck = block((-length / 2 - deck_x, -width / 2 - deck_y, 0.0), (length / 2 + deck_x, width / 2 + deck_y, height))
    basin = _basin_cut(-length / 2, length / 2, -width / 2, width / 2, 0.1, p.uniform("basin_radius", 0.12, 0.2))
    step_d, step_h = p.uniform("step_depth", 0.2, 0.3), height * p.uniform("step_fraction", 0.4, 0.55)
    step = block((-length / 2 - deck_x, -width / 2 - deck_y - step_d, 0.0), (length / 2 + deck_x, -width / 2 - deck_y + EMBED_M, step_h))
    return Design(union([difference(deck, [basin]), step]), "none")


def soaking_bathtub(p: ParamSampler) -> Design:
    """Deep Japanese-style soaking tub: short, deep, with rounded corners and a centred basin (c2)."""
    length, width, height = _tub_size(p, (1.0, 1.3), (0.72, 0.9), (0.6, 0.72))
    corner, wall = p.uniform("corner_radius", 0.08, 0.2), p.uniform("wall", 0.04, 0.07)
    outer = rounded_block((-length / 2, -width / 2, 0.0), (length / 2, width / 2, height), corner)
    inner = rounded_block((-length / 2 + wall, -width / 2 + wall, 0.06), (length / 2 - wall, width / 2 - wall, height + 0.1),
                          max(0.02, corner - wall))
    return Design(difference(outer, [inner]), "c2")


BATHTUB_FAMILIES = (
    Family("alcove", alcove_bathtub),
    Family("freestanding_oval", freestanding_bathtub),
    Family("clawfoot", clawfoot_bathtub),
    Family("corner", corner_bathtub),
    Family("drop_in_deck", drop_in_bathtub),
    Family("soaking", soaking_bathtub),
)
"""Bathtub families, in the order variants cycle through them."""
