"""Functional furniture groups: how a bed, a desk, a sofa or a dining set is laid out locally.

Rooms are arranged from groups the way real rooms are (issue 3, part 2): bed + nightstands +
lamps, desk + chair + display + lamp (+ bin), sofa + coffee table (+ floor lamp), TV cabinet +
display, dining table + chairs, and single pieces along walls. These are the support and
wall relations the paper's relation graph (§4.3) feeds on. A group is laid out in its own frame;
:mod:`sim.arrange` then finds it a place in the room.

Group frame: metres, front toward -y like a CAD canonical frame (docs/conventions.md). A wall group's wall
runs along the x-axis at y = 0 and its members stand at y < 0, backs (+y) to the wall; a
free-standing group (a dining set) is centred on its origin. Objects standing on others are
placed on the parent's top (z = top + gap + half height) where a downward ray confirms a
surface.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from shapely import affinity
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from sim.model_geometry import ModelGeometry


@dataclass
class GroupConfig:
    """Spacing inside groups and the scale jitter of placed models."""

    wall_gap_m: float = 0.02
    """Gap between an object's back and its wall, metres."""
    member_gap_m: float = 0.05
    """Gap between side-by-side members of a group (bed and nightstand), metres."""
    chair_pullout_m: tuple[float, float] = (0.06, 0.25)
    """Gap between a chair's front and its table or desk edge, metres."""
    coffee_table_gap_m: tuple[float, float] = (0.35, 0.5)
    """Gap between a sofa's front and its coffee table, metres."""
    support_gap_m: float = 0.001
    """A supported object's bottom floats this far above its parent's top, metres."""
    top_margin_m: float = 0.02
    """A supported object's footprint stays this far inside its parent's top, metres."""
    surface_tolerance_m: float = 0.01
    """A support ray must hit within this of the parent's top, metres."""
    scale_jitter: float = 0.05
    """Models are scaled uniformly by a factor in [1 - jitter, 1 + jitter]."""


@dataclass
class PlacedModel:
    """A catalog model standing in a frame: a group's for a :class:`Member`, the room's for a
    :class:`sim.arrange.PlacedObject`."""

    category: str
    model_id: str
    scale: float
    """Uniform scale applied to the catalog model."""
    size: np.ndarray
    """Scaled extents (3,): width x, depth y, height z, metres."""
    xy: np.ndarray
    """Centre on the frame's floor plane (2,), metres."""
    yaw: float
    """Heading about +z in the frame, radians (0: front toward the frame's -y)."""
    z: float
    """Centre height above the floor, metres."""
    parent: int | None = None
    """Index of the model it stands on (among the group's members, or the room's objects); None on the floor."""

    def footprint(self) -> Polygon:
        """The footprint rectangle in the frame."""
        return rectangle(self.xy, self.yaw, self.size[:2])


class Member(PlacedModel):
    """One object of a group, in the group frame."""


@dataclass
class Group:
    """A functional group laid out in its own frame."""

    name: str
    members: list[Member]
    against_wall: bool
    """True: the frame's y = 0 line goes on a wall; False: the group stands free."""

    def floor_footprints(self) -> list[Polygon]:
        return [m.footprint() for m in self.members if m.parent is None]


def rectangle(centre: np.ndarray, yaw: float, size_xy: np.ndarray) -> Polygon:
    """A rectangle of ``size_xy`` (width, depth) turned by ``yaw`` about ``centre`` (2,)."""
    half_w, half_d = float(size_xy[0]) / 2, float(size_xy[1]) / 2
    corners = np.array([[-half_w, -half_d], [half_w, -half_d], [half_w, half_d], [-half_w, half_d]])
    c, s = math.cos(yaw), math.sin(yaw)
    return Polygon(corners @ np.array([[c, s], [-s, c]]) + np.asarray(centre, dtype=np.float64))


class ModelPicker:
    """Draws catalog models of a split, with a size preference per use."""

    def __init__(self, catalog, split: str, rng: np.random.Generator, config: GroupConfig):
        self.catalog, self.split, self.rng, self.config = catalog, split, rng, config
        self._models: dict[str, list] = {}

    def models(self, category: str) -> list:
        if category not in self._models:
            known = category in self.catalog.categories
            self._models[category] = list(self.catalog.of_category(category, split=self.split)) if known else []
        return self._models[category]

    def has(self, category: str) -> bool:
        return bool(self.models(category))

    def draw(self, category: str, prefer: Callable[[np.ndarray], bool] | None = None) -> tuple[str, float, np.ndarray]:
        """(model id, scale, scaled extents) of a random model, among the preferred ones if any."""
        models = self.models(category)
        if not models:
            raise KeyError(f"no {category} models in the {self.split} split")
        preferred = [m for m in models if prefer is None or prefer(np.asarray(m.extents))]
        model = (preferred or models)[int(self.rng.integers(len(preferred or models)))]
        scale = 1.0 + self.rng.uniform(-self.config.scale_jitter, self.config.scale_jitter)
        return model.id, float(scale), np.asarray(model.extents, dtype=np.float64) * scale


@dataclass
class GroupContext:
    """What group builders draw on."""

    picker: ModelPicker
    geometry: ModelGeometry
    rng: np.random.Generator
    config: GroupConfig = field(default_factory=GroupConfig)

    def member(self, category: str, xy, yaw: float = 0.0,
               prefer: Callable[[np.ndarray], bool] | None = None) -> Member:
        """A floor member of a freshly drawn model, centred at ``xy``."""
        model_id, scale, size = self.picker.draw(category, prefer)
        return Member(category, model_id, scale, size, np.asarray(xy, dtype=np.float64), yaw, size[2] / 2)

    def against_wall(self, category: str, x: float = 0.0, prefer=None) -> Member:
        """A floor member with its back to the group's wall (y = 0), centred at ``x``."""
        model_id, scale, size = self.picker.draw(category, prefer)
        xy = np.array([x, -self.config.wall_gap_m - size[1] / 2])
        return Member(category, model_id, scale, size, xy, 0.0, size[2] / 2)

    def on_top(self, members: list[Member], parent_index: int, category: str,
               offset: Callable[[np.ndarray], np.ndarray], prefer=None) -> Member | None:
        """A member standing on ``members[parent_index]``, facing its way, or None.

        ``offset`` maps the drawn child's size (3,) to its centre (2,) in the parent's frame.

        None when the footprint leaves the parent's top (less the margin), overlaps another
        object on that parent, or a downward ray from its centre or its footprint's inner
        corners finds no surface at the parent's top.
        """
        if not self.picker.has(category):
            return None
        parent = members[parent_index]
        model_id, scale, size = self.picker.draw(category, prefer)
        centre = np.asarray(offset(size), dtype=np.float64)
        local = rectangle(centre, 0.0, size[:2])
        top = box(*(-parent.size[:2] / 2 + self.config.top_margin_m), *(parent.size[:2] / 2 - self.config.top_margin_m))
        if not top.contains(local) or not self._rests_on(parent, local):
            return None
        c, s = math.cos(parent.yaw), math.sin(parent.yaw)
        xy = parent.xy + np.array([[c, -s], [s, c]]) @ centre
        child = Member(category, model_id, scale, size, xy, parent.yaw,
                       parent.z + parent.size[2] / 2 + self.config.support_gap_m + size[2] / 2, parent_index)
        siblings = [m.footprint() for m in members if m.parent == parent_index]
        if siblings and unary_union(siblings).intersects(child.footprint()):
            return None
        return child

    def _rests_on(self, parent: Member, footprint: Polygon) -> bool:
        """Rays down onto the parent's scaled mesh (parent frame) hit its top everywhere needed."""
        inner = affinity.scale(footprint, 0.6, 0.6, origin="centroid")
        probes = np.vstack([np.array(inner.exterior.coords)[:4], np.array(footprint.centroid.coords)])
        top_z = parent.size[2] / 2
        origins = np.column_stack([probes, np.full(len(probes), top_z + 0.5)]) / parent.scale
        mesh = self.geometry.mesh(cad_id=parent.model_id)
        locations, ray_index, _ = mesh.ray.intersects_location(
            origins, np.tile([0.0, 0.0, -1.0], (len(probes), 1)), multiple_hits=False)
        if len(set(ray_index.tolist())) != len(probes):
            return False
        return bool(np.all(locations[:, 2] * parent.scale >= top_z - self.config.surface_tolerance_m))


def _low(height_m: float) -> Callable[[np.ndarray], bool]:
    return lambda extents: extents[2] <= height_m


def _tall(height_m: float) -> Callable[[np.ndarray], bool]:
    return lambda extents: extents[2] >= height_m


def _upright_chair(extents: np.ndarray) -> bool:
    """A desk or dining chair, not a lounge armchair."""
    return extents[0] <= 0.66


def _monitor(extents: np.ndarray) -> bool:
    return extents[0] <= 0.8 and extents[2] <= 0.5


def _television(extents: np.ndarray) -> bool:
    return extents[0] >= 0.7


def _maybe(ctx: GroupContext, probability: float, category: str) -> bool:
    return ctx.picker.has(category) and ctx.rng.random() < probability


def _beside(ctx: GroupContext, main: Member, category: str, side: int, prefer=None) -> Member:
    """A wall member next to ``main`` on ``side`` (-1 left, +1 right along x)."""
    model_id, scale, size = ctx.picker.draw(category, prefer)
    x = main.xy[0] + side * (main.size[0] / 2 + ctx.config.member_gap_m + size[0] / 2)
    return Member(category, model_id, scale, size, np.array([x, -ctx.config.wall_gap_m - size[1] / 2]),
                  0.0, size[2] / 2)


def _with_top_item(ctx: GroupContext, members: list[Member], parent_index: int, category: str,
                   offset: Callable[[np.ndarray], np.ndarray], prefer=None) -> None:
    child = ctx.on_top(members, parent_index, category, offset, prefer=prefer)
    if child is not None:
        members.append(child)


def _toward_back(ctx: GroupContext, parent: Member, side: float = 0.0) -> Callable[[np.ndarray], np.ndarray]:
    """Offset of an item on ``parent``'s top, at its back edge: centred (side 0) or in a back
    corner (side -1 or +1), or part way (between)."""
    room = parent.size[:2] / 2 - ctx.config.top_margin_m - 0.01
    return lambda size: np.array([side * (room[0] - size[0] / 2), room[1] - size[1] / 2])


def bed_group(ctx: GroupContext) -> Group | None:
    """A bed, headboard to the wall, with up to two nightstands, each maybe with a lamp."""
    if not ctx.picker.has("bed"):
        return None
    members = [ctx.against_wall("bed")]
    n_stands = int(ctx.rng.choice([0, 1, 2], p=[0.1, 0.3, 0.6])) if ctx.picker.has("nightstand") else 0
    sides = [-1, 1] if n_stands == 2 else [int(ctx.rng.choice([-1, 1]))] * n_stands
    for side in sides:
        members.append(_beside(ctx, members[0], "nightstand", side))
        if _maybe(ctx, 0.8, "lamp"):
            _with_top_item(ctx, members, len(members) - 1, "lamp", _toward_back(ctx, members[-1]), _low(0.8))
    return Group("bed", members, against_wall=True)


def desk_group(ctx: GroupContext) -> Group | None:
    """A desk to the wall with a chair pulled up, maybe a display, a desk lamp and a bin."""
    if not ctx.picker.has("desk"):
        return None
    members = [ctx.against_wall("desk")]
    desk = members[0]
    if _maybe(ctx, 0.85, "display"):
        _with_top_item(ctx, members, 0, "display", _toward_back(ctx, desk, ctx.rng.uniform(-0.3, 0.3)), _monitor)
    if _maybe(ctx, 0.5, "lamp"):
        _with_top_item(ctx, members, 0, "lamp", _toward_back(ctx, desk, float(ctx.rng.choice([-1, 1]))), _low(0.8))
    if _maybe(ctx, 0.9, "chair"):
        model_id, scale, size = ctx.picker.draw("chair", _upright_chair)
        y = desk.xy[1] - desk.size[1] / 2 - ctx.rng.uniform(*ctx.config.chair_pullout_m) - size[1] / 2
        members.append(Member("chair", model_id, scale, size, np.array([desk.xy[0], y]), math.pi, size[2] / 2))
    if _maybe(ctx, 0.4, "trash_bin"):
        members.append(_beside(ctx, desk, "trash_bin", int(ctx.rng.choice([-1, 1]))))
    return Group("desk", members, against_wall=True)


def sofa_group(ctx: GroupContext) -> Group | None:
    """A sofa to the wall, maybe a coffee table in front and a floor lamp beside."""
    if not ctx.picker.has("sofa"):
        return None
    members = [ctx.against_wall("sofa")]
    sofa = members[0]
    if _maybe(ctx, 0.8, "table"):
        model_id, scale, size = ctx.picker.draw("table", _low(0.55))
        y = sofa.xy[1] - sofa.size[1] / 2 - ctx.rng.uniform(*ctx.config.coffee_table_gap_m) - size[1] / 2
        members.append(Member("table", model_id, scale, size, np.array([sofa.xy[0], y]), 0.0, size[2] / 2))
    if _maybe(ctx, 0.4, "lamp"):
        members.append(_beside(ctx, sofa, "lamp", int(ctx.rng.choice([-1, 1])), _tall(1.0)))
    return Group("sofa", members, against_wall=True)


def media_group(ctx: GroupContext) -> Group | None:
    """A low cabinet to the wall carrying a display."""
    if not (ctx.picker.has("cabinet") and ctx.picker.has("display")):
        return None
    members = [ctx.against_wall("cabinet", prefer=_low(1.0))]
    _with_top_item(ctx, members, 0, "display", lambda size: np.zeros(2), _television)
    return Group("media", members, against_wall=True)


def dining_group(ctx: GroupContext) -> Group | None:
    """A free-standing table with chairs along its long sides (and maybe its ends), facing it."""
    if not (ctx.picker.has("table") and ctx.picker.has("chair")):
        return None
    table = ctx.member("table", (0.0, 0.0), prefer=lambda e: e[0] >= 1.0 and e[2] >= 0.65)
    members = [table]
    chair_id, chair_scale, chair_size = ctx.picker.draw("chair", _upright_chair)
    width, depth = table.size[:2]
    per_side = max(1, min(3, int((width - 0.1) // (chair_size[0] + 0.2))))
    pullout = ctx.rng.uniform(*ctx.config.chair_pullout_m)
    slots = []
    for side, yaw in ((-1, math.pi), (1, 0.0)):
        if side == -1 or ctx.rng.random() < 0.85:
            for x in (np.arange(per_side) - (per_side - 1) / 2) * (width / per_side):
                slots.append(((x, side * (depth / 2 + pullout + chair_size[1] / 2)), yaw))
    if width >= 1.4 and ctx.rng.random() < 0.5:
        for side, yaw in ((-1, math.pi / 2), (1, -math.pi / 2)):
            slots.append(((side * (width / 2 + pullout + chair_size[1] / 2), 0.0), yaw))
    for xy, yaw in slots:
        members.append(Member("chair", chair_id, chair_scale, chair_size, np.array(xy, dtype=float), yaw,
                              chair_size[2] / 2))
    return Group("dining", members, against_wall=False)


def _single(category: str, prefer=None, top_item: str | None = None) -> Callable[[GroupContext], Group | None]:
    """A builder of one piece with its back to a wall (maybe with ``top_item`` on it)."""

    def build(ctx: GroupContext) -> Group | None:
        if not ctx.picker.has(category):
            return None
        members = [ctx.against_wall(category, prefer=prefer)]
        if top_item is not None and members[0].size[2] <= 1.3 and _maybe(ctx, 0.5, top_item):
            _with_top_item(ctx, members, 0, top_item, _toward_back(ctx, members[0]), _low(0.8))
        return Group(category, members, against_wall=True)

    return build


def storage_group(ctx: GroupContext) -> Group | None:
    """A bookshelf or a cabinet to the wall (a low cabinet may carry a lamp)."""
    choices = [c for c in ("bookshelf", "cabinet") if ctx.picker.has(c)]
    if not choices:
        return None
    return _single(str(ctx.rng.choice(choices)), top_item="lamp")(ctx)


def reading_group(ctx: GroupContext) -> Group | None:
    """An armchair to the wall with a nightstand as side table, maybe a lamp on it."""
    if not (ctx.picker.has("chair") and ctx.picker.has("nightstand")):
        return None
    members = [ctx.against_wall("chair", prefer=lambda extents: not _upright_chair(extents))]
    members.append(_beside(ctx, members[0], "nightstand", int(ctx.rng.choice([-1, 1]))))
    if _maybe(ctx, 0.7, "lamp"):
        _with_top_item(ctx, members, 1, "lamp", _toward_back(ctx, members[1]), _low(0.8))
    return Group("reading", members, against_wall=True)


GROUP_BUILDERS: dict[str, Callable[[GroupContext], Group | None]] = {
    "bed": bed_group,
    "desk": desk_group,
    "sofa": sofa_group,
    "media": media_group,
    "dining": dining_group,
    "storage": storage_group,
    "reading": reading_group,
    "toilet": _single("toilet"),
    "bathtub": _single("bathtub"),
    "trash_bin": _single("trash_bin"),
    "floor_lamp": _single("lamp", prefer=_tall(1.0)),
    "wall_chair": _single("chair"),
    "plant": _single("plant"),
    "nightstand": _single("nightstand", top_item="lamp"),
}
"""Group name -> builder; a builder returns None when the catalog split lacks its main piece."""
