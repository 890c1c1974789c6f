"""Cabinet, bookshelf and nightstand families of the procedural CAD catalog.

Case goods are a carcass (a box on a plinth, legs or feet) with drawer and door fronts and pulls
on its -y face, or with open compartments cut out of it (bookshelves, cubbies). Cabinets: two-door
cupboards, chests of drawers, sideboards, file cabinets, tall cupboards and TV stands.
Bookshelves: open frames (front and back alike, hence c2), backed cases with optional lower
doors, cube grids, leaning ladders, metal etageres and two-column staggered cases.
Nightstands: drawer over cubby, chests, mid-century on splayed legs, drawer over door, and open
frames with a drawer. The top is always the highest point.
Local frame: floor z = 0, centred on x = 0, front toward -y.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from sim.catalog.shapes import (
    EMBED_M,
    FRONT_PROUD_M,
    HANDLE_STYLES,
    Design,
    Family,
    ParamSampler,
    block,
    corner_legs,
    difference,
    door_front,
    drawer_front,
    mirrored_x,
    mirrored_xy,
    prism_x,
    rod,
    union,
)

BASES = ("plinth", "legs", "feet")
"""What a carcass stands on."""


class _Carcass:
    """A box body whose fronts' outer faces lie at y = -depth/2, standing on its base (m)."""

    def __init__(self, width: float, depth: float, height: float, base: str, base_h: float):
        if base not in BASES:
            raise ValueError(f"base: expected one of {BASES}, got {base!r}")
        self.width, self.depth, self.height, self.base, self.base_h = width, depth, height, base, base_h
        self.face_y = -depth / 2 + FRONT_PROUD_M

    @classmethod
    def sample(cls, p: ParamSampler, width: tuple[float, float], depth: tuple[float, float],
               height: tuple[float, float]) -> _Carcass:
        base = p.choice("base", BASES)
        base_h = p.uniform("base_height", 0.04, 0.08) if base == "plinth" else p.uniform("base_height", 0.08, 0.2)
        return cls(p.uniform("width", *width), p.uniform("depth", *depth), p.uniform("height", *height), base, base_h)

    def box(self) -> m3d.Manifold:
        """The box alone, from the base up to the top, behind the fronts."""
        return block((-self.width / 2, self.face_y, self.base_h), (self.width / 2, self.depth / 2, self.height))

    def body(self) -> list[m3d.Manifold]:
        """The box and its base."""
        parts = [self.box()]
        z_top = self.base_h + EMBED_M
        if self.base == "plinth":
            parts.append(block((-self.width / 2 + 0.02, self.face_y + 0.03, 0.0), (self.width / 2 - 0.02, self.depth / 2 - 0.02, z_top)))
        elif self.base == "legs":
            parts += corner_legs("tapered", self.width / 2 - 0.04, self.depth / 2 - 0.05, 0.0, z_top, 0.04)
        else:
            parts += mirrored_xy(block((self.width / 2 - 0.07, self.depth / 2 - 0.07, 0.0), (self.width / 2 - 0.01, self.depth / 2 - 0.01, z_top)))
        return parts

    def drawers(self, x0: float, x1: float, z0: float, z1: float, count: int, handle: str) -> list[m3d.Manifold]:
        """``count`` drawer fronts stacked between z0 and z1."""
        edges = np.linspace(z0, z1, count + 1)
        return [drawer_front(x0, x1, a, b, self.face_y, handle) for a, b in zip(edges[:-1], edges[1:], strict=True)]

    def door_pair(self, x0: float, x1: float, z0: float, z1: float, handle: str) -> list[m3d.Manifold]:
        """Two doors meeting in the middle of [x0, x1]."""
        mid = (x0 + x1) / 2
        return [door_front(x0, mid, z0, z1, self.face_y, handle, hinge_left=True),
                door_front(mid, x1, z0, z1, self.face_y, handle, hinge_left=False)]


def two_door_cabinet(p: ParamSampler) -> Design:
    """Cupboard with a pair of doors, optionally a row of drawers above them."""
    case = _Carcass.sample(p, (0.6, 1.0), (0.4, 0.55), (0.75, 1.1))
    handle = p.choice("handle", HANDLE_STYLES)
    parts = case.body()
    door_top = case.height - 0.02
    if p.flag("drawer_row", 0.5):
        door_top = case.height - 0.18
        parts += case.drawers(-case.width / 2, 0.0, door_top, case.height - 0.02, 1, handle)
        parts += case.drawers(0.0, case.width / 2, door_top, case.height - 0.02, 1, handle)
    parts += case.door_pair(-case.width / 2, case.width / 2, case.base_h + 0.02, door_top, handle)
    return Design(union(parts), "none")


def drawer_chest(p: ParamSampler) -> Design:
    """Chest of drawers (dresser): one or two columns of three to six drawers; the top row may be split."""
    case = _Carcass.sample(p, (0.7, 1.2), (0.42, 0.55), (0.7, 1.3))
    handle, rows = p.choice("handle", HANDLE_STYLES), p.integer("rows", 3, 6)
    columns = p.integer("columns", 1, 2)
    parts = case.body()
    edges = np.linspace(case.base_h + 0.02, case.height - 0.02, rows + 1)
    split_top = columns == 1 and p.flag("split_top", 0.5)
    col_edges = np.linspace(-case.width / 2 + 0.02, case.width / 2 - 0.02, columns + 1)
    for a, b in zip(col_edges[:-1], col_edges[1:], strict=True):
        parts += case.drawers(a, b, edges[0], edges[-2], rows - 1, handle)
        if not split_top:
            parts += case.drawers(a, b, edges[-2], edges[-1], 1, handle)
    if split_top:
        parts += case.drawers(col_edges[0], 0.0, edges[-2], edges[-1], 1, handle)
        parts += case.drawers(0.0, col_edges[-1], edges[-2], edges[-1], 1, handle)
    return Design(union(parts), "none")


def sideboard(p: ParamSampler) -> Design:
    """Low, wide sideboard on legs: three or four bays of doors and drawer stacks."""
    case = _Carcass.sample(p, (1.4, 1.9), (0.4, 0.5), (0.7, 0.9))
    case.base, case.base_h = "legs", p.uniform("leg_height", 0.12, 0.22)
    handle, bays = p.choice("handle", HANDLE_STYLES), p.integer("bays", 3, 4)
    parts = case.body()
    edges = np.linspace(-case.width / 2 + 0.02, case.width / 2 - 0.02, bays + 1)
    z0, z1 = case.base_h + 0.02, case.height - 0.02
    for index, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        if index % 2 == 1:
            parts += case.drawers(a, b, z0, z1, p.integer(f"bay{index}_drawers", 2, 4), handle)
        else:
            parts.append(door_front(a, b, z0, z1, case.face_y, handle, hinge_left=index == 0))
    return Design(union(parts), "none")


def file_cabinet(p: ParamSampler) -> Design:
    """Narrow, deep steel file cabinet: two to four drawers with bar pulls and label slots."""
    case = _Carcass(p.uniform("width", 0.38, 0.5), p.uniform("depth", 0.55, 0.7), p.uniform("height", 0.7, 1.35),
                    "plinth", 0.05)
    drawers = p.integer("drawers", 2, 4)
    parts = case.body() + case.drawers(-case.width / 2 + 0.01, case.width / 2 - 0.01, 0.06, case.height - 0.01, drawers, "bar")
    edges = np.linspace(0.06, case.height - 0.01, drawers + 1)
    front = -case.depth / 2
    for top in edges[1:]:
        parts.append(block((-0.05, front - 0.006, top - 0.05), (0.05, front + EMBED_M, top - 0.02)))
    return Design(union(parts), "none")


def tall_cupboard(p: ParamSampler) -> Design:
    """Tall cupboard / wardrobe: two full-height doors, optional drawers below, a crown cap on top."""
    case = _Carcass.sample(p, (0.8, 1.2), (0.5, 0.6), (1.75, 2.1))
    handle = p.choice("handle", ("bar", "knob"))
    parts = case.body()
    door_bottom = case.base_h + 0.02
    if p.flag("bottom_drawers", 0.5):
        door_bottom = case.base_h + 0.32
        parts += case.drawers(-case.width / 2 + 0.02, case.width / 2 - 0.02, case.base_h + 0.02, door_bottom, 2, handle)
    parts += case.door_pair(-case.width / 2, case.width / 2, door_bottom, case.height - 0.06, handle)
    parts.append(block((-case.width / 2 - 0.02, -case.depth / 2 - 0.01, case.height - 0.04), (case.width / 2 + 0.02, case.depth / 2, case.height)))
    return Design(union(parts), "none")


def tv_stand(p: ParamSampler) -> Design:
    """Low media console: open compartments above or beside a row of drawers or doors."""
    case = _Carcass.sample(p, (1.2, 1.8), (0.38, 0.5), (0.42, 0.6))
    handle, bays = p.choice("handle", HANDLE_STYLES), p.integer("bays", 2, 4)
    edges = np.linspace(-case.width / 2 + 0.025, case.width / 2 - 0.025, bays + 1)
    split_z = case.base_h + (case.height - case.base_h) * 0.45
    cuts = [block((a + 0.012, -case.depth, split_z + 0.015), (b - 0.012, case.depth / 2 - 0.02, case.height - 0.025))
            for a, b in zip(edges[:-1], edges[1:], strict=True)]
    parts = [difference(union(case.body()), cuts)]
    lower = p.choice("lower", ("drawers", "doors"))
    for index, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        if lower == "drawers":
            parts += case.drawers(a, b, case.base_h + 0.015, split_z, 1, handle)
        else:
            parts.append(door_front(a, b, case.base_h + 0.015, split_z, case.face_y, handle, hinge_left=index % 2 == 0))
    return Design(union(parts), "none")


CABINET_FAMILIES = (
    Family("two_door", two_door_cabinet),
    Family("drawer_chest", drawer_chest),
    Family("sideboard", sideboard),
    Family("file_cabinet", file_cabinet),
    Family("tall_cupboard", tall_cupboard),
    Family("tv_stand", tv_stand),
)
"""Cabinet families, in the order variants cycle through them."""


def _shelf_case(width: float, depth: float, height: float, board: float, shelf_zs: np.ndarray,
                backed: bool, columns: int = 1) -> m3d.Manifold:
    """A box with ``columns`` x shelves compartments cut out; through (c2) or in front of a back panel."""
    rear = depth / 2 - 0.012 if backed else depth
    col_edges = np.linspace(-width / 2 + board, width / 2 - board, columns + 1)
    cuts = []
    for a, b in zip(col_edges[:-1], col_edges[1:], strict=True):
        lo = a + (board / 2 if a > -width / 2 + board else 0.0)
        hi = b - (board / 2 if b < width / 2 - board else 0.0)
        cuts += [block((lo, -depth, z0), (hi, rear, z1 - board)) for z0, z1 in zip(shelf_zs[:-1], shelf_zs[1:], strict=True)]
    return difference(block((-width / 2, -depth / 2, 0.0), (width / 2, depth / 2, height)), cuts)


def _shelf_levels(p: ParamSampler, bottom: float, top: float, spacing: tuple[float, float]) -> np.ndarray:
    """Shelf board heights from bottom to top (compartment boundaries), evenly spaced."""
    count = max(1, int(round((top - bottom) / p.uniform("shelf_spacing", *spacing))))
    return np.linspace(bottom, top, count + 1)


def open_bookshelf(p: ParamSampler) -> Design:
    """Backless bookcase: sides, top, plinth and two to six shelves; front and back alike (c2)."""
    width, depth, height = p.uniform("width", 0.6, 1.2), p.uniform("depth", 0.25, 0.4), p.uniform("height", 0.8, 2.0)
    board = p.uniform("board", 0.018, 0.03)
    levels = _shelf_levels(p, p.uniform("plinth_height", 0.05, 0.1), height, (0.28, 0.4))
    return Design(_shelf_case(width, depth, height, board, levels, backed=False), "c2")


def backed_bookshelf(p: ParamSampler) -> Design:
    """Bookcase with a back panel; optional cupboard doors over the lowest compartments."""
    width, depth, height = p.uniform("width", 0.6, 1.2), p.uniform("depth", 0.25, 0.4), p.uniform("height", 1.0, 2.1)
    board = p.uniform("board", 0.018, 0.03)
    levels = _shelf_levels(p, p.uniform("plinth_height", 0.05, 0.1), height, (0.28, 0.4))
    parts = [_shelf_case(width, depth, height, board, levels, backed=True)]
    if p.flag("lower_doors", 0.5) and len(levels) > 3:
        face = -depth / 2
        parts.append(door_front(-width / 2, 0.0, levels[0], levels[1] - board / 2, face + FRONT_PROUD_M, "knob", hinge_left=True))
        parts.append(door_front(0.0, width / 2, levels[0], levels[1] - board / 2, face + FRONT_PROUD_M, "knob", hinge_left=False))
    return Design(union(parts), "none")


def cube_grid_shelf(p: ParamSampler) -> Design:
    """Cube storage grid (2-5 x 1-5 square cells); backless grids are c2."""
    cell, board = p.uniform("cell", 0.3, 0.36), p.uniform("board", 0.02, 0.04)
    columns, rows = p.integer("columns", 2, 5), p.integer("rows", 1, 5)
    depth = p.uniform("depth", 0.33, 0.4)
    backed = p.flag("back_panel", 0.5)
    width, height = columns * cell + board, rows * cell + board
    levels = board + cell * np.arange(rows + 1)
    solid = _shelf_case(width, depth, height, board, levels, backed=backed, columns=columns)
    return Design(solid, "none" if backed else "c2")


def ladder_shelf(p: ParamSampler) -> Design:
    """Leaning ladder shelf: slanted front rails, vertical rear rails, shelves deeper toward the floor."""
    width, height = p.uniform("width", 0.5, 0.9), p.uniform("height", 1.4, 1.9)
    depth, top_depth = p.uniform("depth", 0.35, 0.48), p.uniform("top_depth", 0.18, 0.25)
    rail = 0.035
    rear = depth / 2
    front_bottom, front_top = -depth / 2, rear - top_depth
    rail_yz = [(front_bottom, 0.0), (front_bottom + rail, 0.0), (front_top + rail, height), (front_top, height)]
    parts = mirrored_x(prism_x(rail_yz, width / 2 - rail, width / 2))
    parts += mirrored_x(block((width / 2 - rail, rear - rail, 0.0), (width / 2, rear, height)))
    shelves = p.integer("shelves", 3, 5)
    for z in np.linspace(0.15, height - 0.05, shelves):
        front_y = front_bottom + (front_top - front_bottom) * z / height
        parts.append(block((-width / 2 + EMBED_M, front_y, z - 0.02), (width / 2 - EMBED_M, rear - EMBED_M, z)))
    return Design(union(parts), "none")


def etagere(p: ParamSampler) -> Design:
    """Metal etagere: four round posts, thin shelves, X braces on both ends (c2)."""
    width, depth, height = p.uniform("width", 0.6, 1.0), p.uniform("depth", 0.3, 0.45), p.uniform("height", 1.2, 1.9)
    post_r, shelves = p.uniform("post_radius", 0.01, 0.016), p.integer("shelves", 3, 6)
    hx, hy = width / 2 - post_r, depth / 2 - post_r
    parts = mirrored_xy(rod((hx, hy, 0.0), (hx, hy, height), post_r))
    for z in np.linspace(0.1, height - 0.01, shelves):
        parts.append(block((-hx, -hy, z - 0.015), (hx, hy, z)))
    brace = union([rod((hx, -hy, 0.1), (hx, hy, height - 0.01), 0.005), rod((hx, hy, 0.1), (hx, -hy, height - 0.01), 0.005)])
    parts += mirrored_x(brace)
    return Design(union(parts), "c2")


def staggered_bookshelf(p: ParamSampler) -> Design:
    """Two-column bookcase with a back panel whose columns have shelves at different heights."""
    width, depth, height = p.uniform("width", 0.7, 1.2), p.uniform("depth", 0.28, 0.38), p.uniform("height", 1.2, 2.0)
    board = p.uniform("board", 0.018, 0.03)
    left = _shelf_levels(p, 0.06, height, (0.3, 0.4))
    right_count = max(2, len(left) - 1 + p.integer("extra_shelves", -1, 1))
    right = np.linspace(0.06, height, right_count + 1)
    halves = [_shelf_case(width / 2 + board / 2, depth, height, board, levels, backed=True).translate((sign * (width / 4 - board / 4), 0.0, 0.0))
              for sign, levels in ((-1.0, left), (1.0, right))]
    return Design(union(halves), "none")


BOOKSHELF_FAMILIES = (
    Family("open_frame", open_bookshelf),
    Family("backed_case", backed_bookshelf),
    Family("cube_grid", cube_grid_shelf),
    Family("ladder", ladder_shelf),
    Family("etagere", etagere),
    Family("staggered", staggered_bookshelf),
)
"""Bookshelf families, in the order variants cycle through them."""


def _nightstand_case(p: ParamSampler, base: str | None = None) -> _Carcass:
    case = _Carcass.sample(p, (0.4, 0.6), (0.35, 0.45), (0.45, 0.65))
    if base is not None:
        case.base, case.base_h = base, p.uniform("leg_height", 0.12, 0.22) if base == "legs" else 0.05
    return case


def drawer_cubby_nightstand(p: ParamSampler) -> Design:
    """A drawer over an open cubby."""
    case = _nightstand_case(p)
    handle = p.choice("handle", HANDLE_STYLES)
    drawer_z = case.height - p.uniform("drawer_height", 0.12, 0.18)
    cubby = block((-case.width / 2 + 0.02, -case.depth, case.base_h + 0.02), (case.width / 2 - 0.02, case.depth / 2 - 0.015, drawer_z - 0.02))
    parts = [difference(union(case.body()), [cubby])]
    parts += case.drawers(-case.width / 2, case.width / 2, drawer_z, case.height - 0.015, 1, handle)
    return Design(union(parts), "none")


def chest_nightstand(p: ParamSampler) -> Design:
    """Small chest of two or three drawers."""
    case = _nightstand_case(p)
    handle, drawers = p.choice("handle", HANDLE_STYLES), p.integer("drawers", 2, 3)
    parts = case.body() + case.drawers(-case.width / 2, case.width / 2, case.base_h + 0.015, case.height - 0.015, drawers, handle)
    return Design(union(parts), "none")


def mid_century_nightstand(p: ParamSampler) -> Design:
    """A one- or two-drawer box raised on splayed round legs."""
    case = _nightstand_case(p, base="legs")
    handle, drawers = p.choice("handle", ("knob", "lip")), p.integer("drawers", 1, 2)
    parts = [case.box()]
    splay = p.uniform("leg_splay", 0.02, 0.05)
    top = (case.width / 2 - 0.05, case.depth / 2 - 0.05, case.base_h + EMBED_M)
    parts += mirrored_xy(rod(top, (top[0] + splay, top[1] + splay, 0.0), 0.014))
    parts += case.drawers(-case.width / 2, case.width / 2, case.base_h + 0.015, case.height - 0.015, drawers, handle)
    return Design(union(parts), "none")


def door_nightstand(p: ParamSampler) -> Design:
    """A drawer over a single hinged door."""
    case = _nightstand_case(p)
    handle = p.choice("handle", HANDLE_STYLES)
    drawer_z = case.height - p.uniform("drawer_height", 0.1, 0.16)
    parts = case.body() + case.drawers(-case.width / 2, case.width / 2, drawer_z, case.height - 0.015, 1, handle)
    parts.append(door_front(-case.width / 2, case.width / 2, case.base_h + 0.015, drawer_z, case.face_y, handle,
                            hinge_left=p.flag("hinge_left", 0.5)))
    return Design(union(parts), "none")


def open_frame_nightstand(p: ParamSampler) -> Design:
    """Open frame: top with a shallow drawer under it, a shelf near the floor, four square legs."""
    width, depth, height = p.uniform("width", 0.4, 0.55), p.uniform("depth", 0.35, 0.42), p.uniform("height", 0.5, 0.65)
    leg_t, handle = p.uniform("leg_thickness", 0.025, 0.04), p.choice("handle", ("knob", "lip"))
    half_x, half_y = width / 2 - leg_t / 2, depth / 2 - leg_t / 2
    face = -half_y + leg_t / 2
    box_z = height - 0.12
    parts = [block((-width / 2, -depth / 2, height - 0.025), (width / 2, depth / 2, height)),
             block((-half_x, face, box_z), (half_x, half_y, height - 0.02)),
             block((-half_x, -half_y, 0.1), (half_x, half_y, 0.12))]
    parts += corner_legs("square", half_x, half_y, 0.0, height - 0.02, leg_t)
    parts.append(drawer_front(-half_x + leg_t / 2, half_x - leg_t / 2, box_z, height - 0.025, face, handle))
    return Design(union(parts), "none")


NIGHTSTAND_FAMILIES = (
    Family("drawer_cubby", drawer_cubby_nightstand),
    Family("chest", chest_nightstand),
    Family("mid_century", mid_century_nightstand),
    Family("drawer_door", door_nightstand),
    Family("open_frame", open_frame_nightstand),
)
"""Nightstand families, in the order variants cycle through them."""
