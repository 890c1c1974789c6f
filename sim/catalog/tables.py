"""Table and desk families of the procedural CAD catalog.

Tables: rectangular and square four-leg dining tables, round pedestal tables, trestle tables,
coffee tables (rectangular and round) and square side tables; their declared symmetry follows
their plan (rectangular c2, square c4, round on a round base inf). Desks: writing desks with a
drawer band, single and double pedestal desks, L-shaped corner desks, steel-frame desks with a
modesty panel and panel-sided desks; a desk always has a front, so none is symmetric.
The top is always the highest point, so rooms can stand things on ``extents[2]``.
Local frame: floor z = 0, centred on x = 0, front toward -y.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from sim.catalog.shapes import (
    EMBED_M,
    HANDLE_STYLES,
    LEG_STYLES,
    SEGMENTS_LARGE,
    Design,
    Family,
    ParamSampler,
    block,
    corner_legs,
    cylinder,
    drawer_front,
    mirrored_x,
    mirrored_xy,
    revolved,
    rod,
    rotated_copies,
    rounded_block,
    union,
)


def _top(width: float, depth: float, z_top: float, thickness: float, corner_r: float) -> m3d.Manifold:
    """A table top centred on the origin whose upper face is at ``z_top``."""
    lo, hi = (-width / 2, -depth / 2, z_top - thickness), (width / 2, depth / 2, z_top)
    return rounded_block(lo, hi, corner_r) if corner_r > 0.004 else block(lo, hi)


def _aprons(half_x: float, half_y: float, z_top: float, height: float, thickness: float = 0.02) -> list[m3d.Manifold]:
    """Four rails under a top between the legs, symmetric under both mirrors."""
    z0, z1 = z_top - height, z_top + EMBED_M
    front = block((-half_x, -half_y - thickness / 2, z0), (half_x, -half_y + thickness / 2, z1))
    side = block((half_x - thickness / 2, -half_y, z0), (half_x + thickness / 2, half_y, z1))
    return [*mirrored_xy(front)[::2], *mirrored_x(side)]


def four_leg_table(p: ParamSampler, square: bool) -> Design:
    """Dining table on four legs with an optional apron; square tops are c4, oblong ones c2."""
    if square:
        width = depth = p.uniform("side", 0.75, 1.0)
    else:
        width, depth = p.uniform("width", 1.2, 2.0), p.uniform("depth", 0.75, 1.0)
    height, top_t = p.uniform("height", 0.72, 0.77), p.uniform("top_thickness", 0.025, 0.05)
    leg_t, style = p.uniform("leg_thickness", 0.04, 0.08), p.choice("leg_style", LEG_STYLES)
    inset = p.uniform("leg_inset", 0.03, 0.1)
    corner_r = p.uniform("corner_radius", 0.0, 0.1)
    half_x, half_y = width / 2 - inset - leg_t / 2, depth / 2 - inset - leg_t / 2
    z_under = height - top_t
    parts = [_top(width, depth, height, top_t, corner_r)]
    parts += corner_legs(style, half_x, half_y, 0.0, z_under + EMBED_M, leg_t)
    if p.flag("apron", 0.6):
        parts += _aprons(half_x, half_y, z_under, p.uniform("apron_height", 0.06, 0.12))
    return Design(union(parts), "c4" if square else "c2")


def rectangular_table(p: ParamSampler) -> Design:
    """Oblong four-leg dining table (c2)."""
    return four_leg_table(p, square=False)


def square_table(p: ParamSampler) -> Design:
    """Square four-leg dining table (c4)."""
    return four_leg_table(p, square=True)


def pedestal_table(p: ParamSampler) -> Design:
    """Round top on a central column, standing on a round foot (inf) or four splayed feet (c4)."""
    diameter, height = p.uniform("diameter", 0.8, 1.2), p.uniform("height", 0.72, 0.76)
    top_t, column_r = p.uniform("top_thickness", 0.025, 0.045), p.uniform("column_radius", 0.04, 0.08)
    foot = p.choice("foot", ("disc", "cross"))
    parts = [cylinder((0, 0), height - top_t, height, diameter / 2, segments=SEGMENTS_LARGE + 8)]
    profile = [(0.0, 0.03), (column_r * 1.6, 0.03), (column_r, 0.12), (column_r * 0.8, height / 2),
               (column_r, height - top_t - 0.05), (column_r * 1.8, height - top_t + EMBED_M),
               (0.0, height - top_t + EMBED_M)]
    parts.append(revolved(profile, segments=32))
    if foot == "disc":
        parts.append(cylinder((0, 0), 0.0, 0.035, p.uniform("foot_radius", 0.25, 0.32), segments=SEGMENTS_LARGE))
        return Design(union(parts), "inf")
    reach = p.uniform("foot_reach", 0.28, 0.36)
    parts += rotated_copies(rod((0.0, 0.0, 0.05), (reach, 0.0, 0.015), 0.03), 4, phase=np.pi / 4)
    parts += rotated_copies(cylinder((reach, 0.0), 0.0, 0.03, 0.03), 4, phase=np.pi / 4)
    return Design(union(parts), "c4")


def trestle_table(p: ParamSampler) -> Design:
    """Trestle table: two I-shaped end frames joined by a stretcher (c2)."""
    width, depth = p.uniform("width", 1.5, 2.2), p.uniform("depth", 0.8, 1.0)
    height, top_t = p.uniform("height", 0.72, 0.77), p.uniform("top_thickness", 0.035, 0.06)
    post_t = p.uniform("post_thickness", 0.06, 0.1)
    x = width / 2 - p.uniform("end_inset", 0.15, 0.3)
    foot_half = depth / 2 - 0.06
    z_under = height - top_t
    end = [block((x - post_t / 2, -foot_half, 0.0), (x + post_t / 2, foot_half, 0.06)),
           block((x - post_t / 2, -post_t / 2, 0.05), (x + post_t / 2, post_t / 2, z_under - 0.05)),
           block((x - post_t / 2, -foot_half + 0.05, z_under - 0.06), (x + post_t / 2, foot_half - 0.05, z_under + EMBED_M))]
    parts = [_top(width, depth, height, top_t, 0.0)]
    parts += [m for part in end for m in mirrored_x(part)]
    stretcher_z = p.uniform("stretcher_height", 0.2, 0.35)
    parts.append(block((-x, -0.025, stretcher_z), (x, 0.025, stretcher_z + 0.06)))
    return Design(union(parts), "c2")


def coffee_table(p: ParamSampler) -> Design:
    """Low rectangular coffee table: legs, waterfall side panels or a sled frame; lower shelf optional (c2)."""
    width, depth = p.uniform("width", 0.9, 1.3), p.uniform("depth", 0.5, 0.7)
    height, top_t = p.uniform("height", 0.36, 0.46), p.uniform("top_thickness", 0.02, 0.05)
    support = p.choice("support", ("legs", "panels", "sled"))
    z_under = height - top_t
    parts = [_top(width, depth, height, top_t, p.uniform("corner_radius", 0.0, 0.06))]
    if support == "legs":
        leg_t = p.uniform("leg_thickness", 0.035, 0.06)
        half_x, half_y = width / 2 - 0.05, depth / 2 - 0.05
        parts += corner_legs(p.choice("leg_style", LEG_STYLES), half_x, half_y, 0.0, z_under + EMBED_M, leg_t)
        shelf_zone = (half_x + leg_t / 2, half_y + leg_t / 2)
    elif support == "panels":
        panel_t = p.uniform("panel_thickness", 0.02, 0.05)
        parts += mirrored_x(block((width / 2 - panel_t, -depth / 2, 0.0), (width / 2, depth / 2, z_under + EMBED_M)))
        shelf_zone = (width / 2 - panel_t + EMBED_M, depth / 2)
    else:
        x, half_y, tube = width / 2 - 0.06, depth / 2 - 0.04, 0.012
        loop = [(x, -half_y, z_under), (x, -half_y, tube), (x, half_y, tube), (x, half_y, z_under)]
        parts += mirrored_x(union([rod(a, b, tube) for a, b in zip(loop[:-1], loop[1:], strict=True)]))
        shelf_zone = (x + tube, half_y)
    if p.flag("lower_shelf", 0.5):
        shelf_z = p.uniform("shelf_height", 0.08, 0.15)
        parts.append(block((-shelf_zone[0], -shelf_zone[1], shelf_z), (shelf_zone[0], shelf_zone[1], shelf_z + 0.02)))
    return Design(union(parts), "c2")


def round_coffee_table(p: ParamSampler) -> Design:
    """Low round coffee or side table on a drum (inf) or on four legs (c4)."""
    diameter, height = p.uniform("diameter", 0.5, 1.0), p.uniform("height", 0.35, 0.55)
    top_t = p.uniform("top_thickness", 0.02, 0.05)
    parts = [cylinder((0, 0), height - top_t, height, diameter / 2, segments=SEGMENTS_LARGE)]
    if p.choice("support", ("drum", "legs")) == "drum":
        drum_r = diameter / 2 * p.uniform("drum_ratio", 0.5, 0.85)
        parts.append(cylinder((0, 0), 0.0, height - top_t + EMBED_M, drum_r, segments=SEGMENTS_LARGE))
        return Design(union(parts), "inf")
    leg_t = p.uniform("leg_thickness", 0.03, 0.05)
    half = diameter / 2 * 0.62
    splay = p.uniform("leg_splay", 0.0, 0.05)
    parts += rotated_copies(rod((half, 0.0, height - top_t + EMBED_M), (half + splay, 0.0, 0.0), leg_t / 2), 4)
    return Design(union(parts), "c4")


def side_table(p: ParamSampler) -> Design:
    """Small square side table, optionally with a shelf between the legs (c4)."""
    side, height = p.uniform("side", 0.4, 0.58), p.uniform("height", 0.48, 0.62)
    top_t, leg_t = p.uniform("top_thickness", 0.02, 0.04), p.uniform("leg_thickness", 0.03, 0.05)
    half = side / 2 - leg_t / 2 - 0.01
    parts = [_top(side, side, height, top_t, 0.0)]
    parts += corner_legs(p.choice("leg_style", LEG_STYLES), half, half, 0.0, height - top_t + EMBED_M, leg_t)
    if p.flag("shelf", 0.6):
        z = p.uniform("shelf_height", 0.1, 0.2)
        parts.append(block((-half, -half, z), (half, half, z + 0.018)))
    return Design(union(parts), "c4")


TABLE_FAMILIES = (
    Family("dining_rectangular", rectangular_table),
    Family("pedestal_round", pedestal_table),
    Family("coffee_rectangular", coffee_table),
    Family("dining_square", square_table),
    Family("trestle", trestle_table),
    Family("coffee_round", round_coffee_table),
    Family("side_square", side_table),
)
"""Table families, in the order variants cycle through them."""


class _DeskTop:
    """The shared proportions of a desk drawn from the sampler (m)."""

    def __init__(self, p: ParamSampler, width_range: tuple[float, float] = (1.0, 1.8)):
        self.width = p.uniform("width", *width_range)
        self.depth = p.uniform("depth", 0.55, 0.8)
        self.height = p.uniform("height", 0.72, 0.76)
        self.top_t = p.uniform("top_thickness", 0.02, 0.04)
        self.handle = p.choice("handle", HANDLE_STYLES)

    @property
    def under(self) -> float:
        """Height of the top's underside (m)."""
        return self.height - self.top_t

    def top(self) -> m3d.Manifold:
        return _top(self.width, self.depth, self.height, self.top_t, 0.0)

    def modesty_panel(self, x0: float, x1: float, z0: float) -> m3d.Manifold:
        """A panel across the back of the knee space, from z0 up to the top."""
        y = self.depth / 2 - 0.04
        return block((x0, y - 0.009, z0), (x1, y + 0.009, self.under + EMBED_M))

    def pedestal(self, x0: float, x1: float, drawers: int) -> list[m3d.Manifold]:
        """A drawer pedestal from the floor to the top between x0 and x1, drawers facing -y."""
        y_face = -self.depth / 2 + 0.03
        parts = [block((x0, y_face, 0.0), (x1, self.depth / 2 - 0.02, self.under + EMBED_M))]
        edges = np.linspace(0.06, self.under - 0.01, drawers + 1)
        parts += [drawer_front(x0, x1, a, b, y_face, self.handle) for a, b in zip(edges[:-1], edges[1:], strict=True)]
        return parts


def writing_desk(p: ParamSampler) -> Design:
    """Four-leg writing desk with a band of one to three drawers under the top at the front."""
    desk = _DeskTop(p, (0.9, 1.5))
    leg_t = p.uniform("leg_thickness", 0.035, 0.06)
    half_x, half_y = desk.width / 2 - leg_t / 2 - 0.02, desk.depth / 2 - leg_t / 2 - 0.02
    band_h = p.uniform("drawer_band_height", 0.1, 0.15)
    y_face = -half_y - leg_t / 2
    parts = [desk.top(), block((-half_x, y_face, desk.under - band_h), (half_x, half_y, desk.under + EMBED_M))]
    parts += corner_legs(p.choice("leg_style", LEG_STYLES), half_x, half_y, 0.0, desk.under - band_h + EMBED_M, leg_t)
    edges = np.linspace(-half_x + leg_t / 2, half_x - leg_t / 2, p.integer("drawers", 1, 3) + 1)
    parts += [drawer_front(a, b, desk.under - band_h, desk.under, y_face, desk.handle) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return Design(union(parts), "none")


def pedestal_desk(p: ParamSampler) -> Design:
    """Office desk with a drawer pedestal on one or both ends; a panel or legs on an open end."""
    desk = _DeskTop(p, (1.2, 1.8))
    double = p.flag("double_pedestal", 0.5)
    ped_w = p.uniform("pedestal_width", 0.38, 0.46)
    drawers = p.integer("drawers", 2, 4)
    side = 1.0 if p.choice("pedestal_side", ("left", "right")) == "right" else -1.0
    parts = [desk.top()]
    ends = (-1.0, 1.0) if double else (side,)
    for end in ends:
        x0, x1 = sorted((end * (desk.width / 2 - 0.02), end * (desk.width / 2 - 0.02 - ped_w)))
        parts += desk.pedestal(x0, x1, drawers)
    if not double:
        x_open = -side * (desk.width / 2 - 0.02)
        x0, x1 = sorted((x_open, x_open + side * 0.025))
        parts.append(block((x0, -desk.depth / 2 + 0.03, 0.0), (x1, desk.depth / 2 - 0.02, desk.under + EMBED_M)))
    inner = desk.width / 2 - 0.02 - ped_w
    panel_x0 = -inner if double or side < 0 else -(desk.width / 2 - 0.03)
    panel_x1 = inner if double or side > 0 else desk.width / 2 - 0.03
    parts.append(desk.modesty_panel(panel_x0 - EMBED_M, panel_x1 + EMBED_M, 0.3))
    return Design(union(parts), "none")


def corner_desk(p: ParamSampler) -> Design:
    """L-shaped corner desk: the return runs forward from the left or right end, on panel legs."""
    desk = _DeskTop(p, (1.3, 1.8))
    desk.depth = p.uniform("main_depth", 0.6, 0.75)
    return_len, return_d = p.uniform("return_length", 0.8, 1.3), p.uniform("return_depth", 0.45, 0.6)
    side = 1.0 if p.choice("return_side", ("left", "right")) == "right" else -1.0
    y_front = desk.depth / 2 - return_len
    x_outer, x_inner = side * desk.width / 2, side * (desk.width / 2 - return_d)
    parts = [desk.top(), block((min(x_outer, x_inner), y_front, desk.under), (max(x_outer, x_inner), 0.0, desk.height))]
    panel_t = 0.025
    parts.append(block((min(x_outer, x_outer - side * panel_t), y_front + 0.02, 0.0),
                       (max(x_outer, x_outer - side * panel_t), desk.depth / 2 - 0.02, desk.under + EMBED_M)))
    far = -side * desk.width / 2
    parts.append(block((min(far, far + side * panel_t), -desk.depth / 2 + 0.02, 0.0),
                       (max(far, far + side * panel_t), desk.depth / 2 - 0.02, desk.under + EMBED_M)))
    parts.append(block((min(x_outer, x_inner) + 0.02, y_front + 0.02, 0.0),
                       (max(x_outer, x_inner) - 0.02, y_front + 0.02 + panel_t, desk.under + EMBED_M)))
    parts.append(desk.modesty_panel(-desk.width / 2 + 0.02, desk.width / 2 - 0.02, 0.35))
    return Design(union(parts), "none")


def frame_desk(p: ParamSampler) -> Design:
    """Steel-frame desk: two T-legs (foot along y, post), a back crossbar and a perforated-style modesty plate."""
    desk = _DeskTop(p, (1.2, 1.8))
    post = p.uniform("post_width", 0.05, 0.08)
    x = desk.width / 2 - p.uniform("leg_inset", 0.05, 0.15)
    foot_half = desk.depth / 2 - 0.04
    leg_parts = [block((x - 0.03, -foot_half, 0.0), (x + 0.03, foot_half, 0.03)),
                 block((x - post / 2, 0.05 - post / 2, 0.02), (x + post / 2, 0.05 + post / 2, desk.under - 0.03)),
                 block((x - 0.025, -foot_half + 0.04, desk.under - 0.04), (x + 0.025, foot_half - 0.04, desk.under + EMBED_M))]
    parts = [desk.top()] + [m for part in leg_parts for m in mirrored_x(part)]
    if p.flag("modesty_panel", 0.7):
        parts.append(desk.modesty_panel(-x, x, desk.under - 0.3))
    else:
        parts.append(block((-x, desk.depth / 2 - 0.08, desk.under - 0.08), (x, desk.depth / 2 - 0.05, desk.under + EMBED_M)))
    parts.append(block((-x, 0.05 - 0.02, 0.35), (x, 0.05 + 0.02, 0.39)))
    return Design(union(parts), "none")


def panel_desk(p: ParamSampler) -> Design:
    """Desk on two full-depth side panels with a low modesty panel and an optional keyboard tray."""
    desk = _DeskTop(p, (1.0, 1.6))
    panel_t = p.uniform("panel_thickness", 0.02, 0.04)
    parts = [desk.top()]
    parts += mirrored_x(block((desk.width / 2 - panel_t, -desk.depth / 2, 0.0), (desk.width / 2, desk.depth / 2, desk.under + EMBED_M)))
    inner = desk.width / 2 - panel_t + EMBED_M
    parts.append(desk.modesty_panel(-inner, inner, p.uniform("modesty_bottom", 0.1, 0.4)))
    if p.flag("keyboard_tray", 0.5):
        tray_w = min(0.7, desk.width - 0.4)
        tray_z = desk.under - 0.07
        parts.append(block((-tray_w / 2, -desk.depth / 2 + 0.05, tray_z), (tray_w / 2, desk.depth / 2 - 0.2, tray_z + 0.018)))
        parts += mirrored_x(block((tray_w / 2 - 0.02, -desk.depth / 2 + 0.1, tray_z), (tray_w / 2, desk.depth / 2 - 0.2, desk.under + EMBED_M)))
    return Design(union(parts), "none")


DESK_FAMILIES = (
    Family("writing_desk", writing_desk),
    Family("pedestal_desk", pedestal_desk),
    Family("corner_l", corner_desk),
    Family("steel_frame", frame_desk),
    Family("panel_sides", panel_desk),
)
"""Desk families, in the order variants cycle through them."""
