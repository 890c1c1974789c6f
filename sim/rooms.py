"""Procedural rooms as SceneSpecs: the evaluation and training worlds (issue 3, part 2).

Stands in for the Scan2CAD/ScanNet scenes of the paper (§6.1): an irregular floor
(:mod:`sim.room_shapes`, 12-60 m², walls 2.4-3 m) furnished with 8-25 catalog models in
functional groups (:mod:`sim.furniture_groups`) placed by :mod:`sim.arrange` — backs to walls,
objects on others, no interpenetration, corridors >= 0.9 m, every region reachable, every object
viewable — and a free robot start. A room's program (bedroom, office, living, dining, bathroom,
studio) decides which groups it gets. Deterministic by seed: the seed picks the shape family
(cycling through all five), every other draw comes from ``numpy.random.default_rng([seed,
attempt])``. Evaluation rooms use the catalog's test-split variants (docs/architecture.md); training rooms
pass ``split="train"``. Models are placed at a uniform scale jittered by ±5 % (GroupConfig).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import Polygon

from common.geometry import yaw_to_quat
from common.scene_spec import RobotStart, SceneSpec, SpecObject
from sim.arrange import (
    ArrangeConfig,
    PlacedObject,
    RoomFurnisher,
    colliding_pairs,
    drop_objects,
    unviewable_objects,
)
from sim.free_space import FreeSpace, free_space_problems, rasterise_free_space
from sim.furniture_groups import GROUP_BUILDERS, GroupContext, ModelPicker
from sim.model_geometry import ModelGeometry
from sim.room_shapes import SHAPE_FAMILIES, RoomShapeConfig, floor_polygon


@dataclass(frozen=True)
class RoomProgram:
    """What a kind of room holds: groups it must get, may get, and fills up with."""

    required: tuple[str, ...]
    """Groups placed first, in order (names of :data:`GROUP_BUILDERS`)."""
    optional: tuple[str, ...]
    """Groups tried next, in a random order."""
    fillers: tuple[str, ...]
    """Single pieces drawn at random until the room holds its target number of objects."""
    area_m2: tuple[float, float]
    """Floor areas this kind of room comes in, m²."""


ROOM_PROGRAMS: dict[str, RoomProgram] = {
    "bedroom": RoomProgram(("bed",), ("desk", "storage", "storage", "reading", "media"),
                           ("storage", "trash_bin", "floor_lamp", "wall_chair", "nightstand", "plant"), (12, 40)),
    "office": RoomProgram(("desk", "desk"), ("storage", "storage", "desk", "sofa", "reading"),
                          ("storage", "trash_bin", "floor_lamp", "wall_chair", "plant"), (12, 60)),
    "living": RoomProgram(("sofa", "media"), ("dining", "storage", "reading", "storage", "desk"),
                          ("storage", "floor_lamp", "trash_bin", "wall_chair", "nightstand", "plant"), (16, 60)),
    "dining": RoomProgram(("dining",), ("storage", "storage", "sofa", "media"),
                          ("storage", "floor_lamp", "wall_chair", "trash_bin", "plant"), (14, 60)),
    "bathroom": RoomProgram(("bathtub", "toilet"), ("storage", "toilet"),
                            ("storage", "trash_bin", "wall_chair", "nightstand", "floor_lamp", "plant"), (12, 28)),
    "studio": RoomProgram(("bed", "sofa", "desk"), ("dining", "toilet", "bathtub", "media", "storage"),
                          ("storage", "trash_bin", "floor_lamp", "wall_chair", "plant"), (25, 60)),
}
"""Room kind -> program."""


@dataclass
class RoomConfig:
    """Limits and densities of generated rooms."""

    shape: RoomShapeConfig = field(default_factory=RoomShapeConfig)
    arrange: ArrangeConfig = field(default_factory=ArrangeConfig)
    wall_height_m: tuple[float, float] = (2.4, 3.0)
    """Wall height range, metres."""
    n_objects: tuple[int, int] = (8, 25)
    """Object count range (objects standing on others included)."""
    objects_base: float = 5.0
    """Target object count = objects_base + objects_per_m2 * area (± objects_spread), clipped."""
    objects_per_m2: float = 0.33
    """Objects per m² of floor."""
    objects_spread: float = 2.0
    """Standard deviation of the target object count."""
    filler_failures: int = 12
    """Failed filler placements after which a room stops filling."""
    start_clearance_m: float = 0.6
    """The robot starts where the nearest obstacle is at least this far, if such a place exists, m."""
    max_attempts: int = 12
    """Whole-room draws before generation gives up."""


def shape_family(seed: int) -> str:
    """The floor family of room ``seed``: seeds cycle through :data:`SHAPE_FAMILIES`."""
    return SHAPE_FAMILIES[seed % len(SHAPE_FAMILIES)]


def generate_room(seed: int, catalog, *, split: str = "test", config: RoomConfig | None = None,
                  geometry: ModelGeometry | None = None) -> SceneSpec:
    """A furnished procedural room, deterministic by ``seed``, using ``split`` catalog variants.

    ``catalog`` is a :class:`common.catalog.Catalog` (``of_category``, ``categories``, ``mesh``);
    ``geometry`` may pass a shared mesh cache. The SceneSpec's name is
    ``"<family>-<kind>-<seed>"``.
    """
    config = config or RoomConfig()
    if split not in ("train", "test"):
        raise ValueError(f"split: expected 'train' or 'test', got {split!r}")
    geometry = geometry or ModelGeometry(catalog)
    family = shape_family(seed)
    for attempt in range(config.max_attempts):
        rng = np.random.default_rng([seed, attempt])
        floor = floor_polygon(family, rng, config.shape)
        area = Polygon(floor).area
        kinds = sorted(k for k, p in ROOM_PROGRAMS.items() if p.area_m2[0] <= area <= p.area_m2[1])
        kind = str(rng.choice(kinds))
        objects, space = _furnish(floor, ROOM_PROGRAMS[kind], catalog, geometry, split, rng, config)
        low, high = config.n_objects
        # Pruning frees space, which can open an enclosed pocket: such a draw is redone.
        if low <= len(objects) <= high and not free_space_problems(space, config.arrange.free_space):
            return SceneSpec(name=f"{family}-{kind}-{seed}", floor=floor,
                             wall_height=float(rng.uniform(*config.wall_height_m)),
                             objects=_spec_objects(objects), robot_start=_robot_start(space, rng, config))
    raise RuntimeError(f"room {seed}: no arrangement with {config.n_objects} objects in "
                       f"{config.max_attempts} attempts")


def _furnish(floor: np.ndarray, program: RoomProgram, catalog, geometry: ModelGeometry, split: str,
             rng: np.random.Generator, config: RoomConfig) -> tuple[list[PlacedObject], FreeSpace]:
    """Objects of a room following ``program``, pruned to the viewable and collision-free ones."""
    furnisher = RoomFurnisher(floor, config.arrange)
    context = GroupContext(ModelPicker(catalog, split, rng, config.arrange.groups), geometry, rng,
                           config.arrange.groups)
    low, high = config.n_objects
    area = Polygon(floor).area
    target = int(np.clip(round(config.objects_base + config.objects_per_m2 * area
                               + rng.normal(0, config.objects_spread)), low, high))

    def add(name: str) -> bool:
        group = GROUP_BUILDERS[name](context)
        if group is None or len(furnisher.objects) + len(group.members) > high:
            return False
        return furnisher.place(group, rng)

    for name in program.required:
        add(name)
    for name in rng.permutation(program.optional):
        if len(furnisher.objects) < target:
            add(str(name))
    failures = 0
    while len(furnisher.objects) < target and failures < config.filler_failures:
        failures += 0 if add(str(rng.choice(program.fillers))) else 1
    objects = furnisher.objects
    space = furnisher.free_space()
    objects = drop_objects(objects, unviewable_objects(objects, space, config.arrange.free_space))
    objects = drop_objects(objects, {max(pair) for pair in colliding_pairs(objects, geometry)})
    footprints = [o.footprint() for o in objects if o.parent is None]
    return objects, rasterise_free_space(floor, footprints, config.arrange.free_space)


def _spec_objects(objects: list[PlacedObject]) -> list[SpecObject]:
    """SceneSpec objects named ``<category>_<k>``, parents by id."""
    counts: dict[str, int] = {}
    ids = []
    for obj in objects:
        ids.append(f"{obj.category}_{counts.get(obj.category, 0)}")
        counts[obj.category] = counts.get(obj.category, 0) + 1
    return [SpecObject(id=ids[i], category=o.category, cad_id=o.model_id,
                       translation=np.array([o.xy[0], o.xy[1], o.z]), rotation=yaw_to_quat(o.yaw),
                       scale=np.full(3, o.scale), parent="floor" if o.parent is None else ids[o.parent])
            for i, o in enumerate(objects)]


def _robot_start(space: FreeSpace, rng: np.random.Generator, config: RoomConfig) -> RobotStart:
    """A random reachable place with clearance (the clearest ones if none has enough), random yaw."""
    robot_space = space.robot_space(config.arrange.free_space)
    clearance = np.where(robot_space, space.clearance_m, 0.0)
    roomy = clearance >= config.start_clearance_m
    cells = space.cell_centres(roomy if roomy.any() else clearance >= clearance.max())
    x, y = cells[int(rng.integers(len(cells)))]
    return RobotStart(x=float(x), y=float(y), yaw=float(rng.uniform(-np.pi, np.pi)))
