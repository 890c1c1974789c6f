"""The simulated room: a pybullet DIRECT world built from a SceneSpec (paper §6.1).

The paper scans Scan2CAD rooms in Habitat; we build each room from a SceneSpec instead: a floor
slab under the floor polygon, walls as vertical slabs along every polygon edge (one mitred ring,
so no cracks open at corners), and every object as its mesh (catalog model or mesh file) placed
with its 9-DoF pose. All geometry is baked into world coordinates once, so the pybullet bodies
the TinyRenderer draws and the meshes the Open3D raycaster intersects are the same triangles.

Ground truth lives here and nowhere else: each object's instance id (1..N, 0 for floor, walls
and background), its SceneSpec id and category. Nothing in this module leaves the simulator.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pybullet
import shapely
import trimesh

from common.geometry import quat_to_matrix
from common.scene_spec import SceneSpec, SpecObject

if TYPE_CHECKING:
    from common.catalog import Catalog

CATEGORY_COLORS: dict[str, tuple[float, float, float]] = {
    "chair": (0.80, 0.36, 0.20),
    "table": (0.58, 0.40, 0.24),
    "desk": (0.42, 0.30, 0.20),
    "sofa": (0.24, 0.40, 0.66),
    "bed": (0.78, 0.72, 0.56),
    "cabinet": (0.62, 0.56, 0.46),
    "bookshelf": (0.48, 0.30, 0.18),
    "nightstand": (0.70, 0.48, 0.30),
    "display": (0.14, 0.14, 0.16),
    "lamp": (0.95, 0.84, 0.38),
    "trash_bin": (0.34, 0.56, 0.36),
    "bathtub": (0.90, 0.92, 0.95),
    "toilet": (0.94, 0.95, 0.97),
    "plant": (0.26, 0.55, 0.24),
}
"""Base colour (linear RGB in [0, 1]) per category; other categories get a colour hashed from the name."""
FLOOR_COLOR = (0.60, 0.54, 0.44)
WALL_COLOR = (0.86, 0.85, 0.80)
PYBULLET_MAX_VERTICES = 131_072
"""pybullet refuses in-memory visual meshes with more vertices than this; larger ones are split."""


@dataclass(frozen=True)
class WorldConfig:
    """How the room's static structure is built."""

    wall_thickness_m: float = 0.10
    """Thickness of the wall slabs, metres (they lie outside the floor polygon)."""
    floor_thickness_m: float = 0.05
    """Thickness of the floor slab below z = 0, metres."""
    color_jitter: float = 0.12
    """Per-object brightness variation (fraction), so neighbours of one category differ in RGB."""


@dataclass
class WorldObject:
    """One SceneSpec object in the world (ground truth; simulator-internal)."""

    instance_id: int
    """1..N in SceneSpec order; the value the renderers write for its pixels."""
    spec_id: str
    """Its SceneSpec id."""
    category: str
    mesh: trimesh.Trimesh
    """Its surface in the world frame (metres)."""
    color: np.ndarray
    """Linear RGB (3,) in [0, 1]."""
    body_ids: tuple[int, ...]
    """pybullet bodies drawing it (more than one only for meshes above pybullet's vertex limit)."""


def category_color(category: str) -> np.ndarray:
    """Base colour (3,) of a category: the table above, else a stable hash of the name."""
    if category in CATEGORY_COLORS:
        return np.array(CATEGORY_COLORS[category])
    hue = zlib.crc32(category.encode()) / 2**32
    return 0.35 + 0.5 * np.abs(np.array([np.sin(2 * np.pi * (hue + k / 3)) for k in range(3)]))


def object_color(obj: SpecObject, jitter: float) -> np.ndarray:
    """An object's colour: its category's, brightened or darkened by a stable per-id amount."""
    shade = 1.0 + jitter * (2 * (zlib.crc32(obj.id.encode()) / 2**32) - 1)
    return np.clip(category_color(obj.category) * shade, 0.0, 1.0)


def placed_mesh(canonical: trimesh.Trimesh, obj: SpecObject) -> trimesh.Trimesh:
    """A canonical-frame mesh scaled, rotated and translated to the object's world pose."""
    vertices = (np.asarray(canonical.vertices) * obj.scale) @ quat_to_matrix(obj.rotation).T + obj.translation
    return trimesh.Trimesh(vertices=vertices, faces=np.asarray(canonical.faces), process=False)


def floor_mesh(floor: shapely.Polygon, config: WorldConfig) -> trimesh.Trimesh:
    """The floor slab: the polygon grown under the walls, top face at z = 0."""
    slab = trimesh.creation.extrude_polygon(
        floor.buffer(config.wall_thickness_m, join_style="mitre"), config.floor_thickness_m)
    slab.apply_translation((0.0, 0.0, -config.floor_thickness_m))
    return slab


def wall_mesh(floor: shapely.Polygon, height_m: float, config: WorldConfig) -> trimesh.Trimesh:
    """All walls as one mitred ring: a slab outside every floor edge, inner faces on the edges."""
    ring = floor.buffer(config.wall_thickness_m, join_style="mitre").difference(floor)
    return trimesh.creation.extrude_polygon(ring, height_m)


class World:
    """A pybullet DIRECT world of one room, with ground truth per object.

    Objects need a catalog when they name a ``cad_id``; ``mesh`` paths are loaded with trimesh.
    """

    def __init__(self, spec: SceneSpec, catalog: Catalog | None = None,
                 config: WorldConfig | None = None) -> None:
        self.spec = spec
        self.config = config or WorldConfig()
        self.floor_polygon = shapely.Polygon(spec.floor)
        if not self.floor_polygon.is_valid or self.floor_polygon.area <= 0:
            raise ValueError(f"SceneSpec {spec.name}: floor polygon is not a simple polygon")
        self.floor = floor_mesh(self.floor_polygon, self.config)
        self.walls = wall_mesh(self.floor_polygon, spec.wall_height, self.config)
        canonical: dict[str, trimesh.Trimesh] = {}
        meshes = [placed_mesh(_canonical_mesh(obj, catalog, canonical), obj) for obj in spec.objects]
        self.client = pybullet.connect(pybullet.DIRECT)
        try:
            self._add_body(self.floor, np.array(FLOOR_COLOR))
            self._add_body(self.walls, np.array(WALL_COLOR))
            self.objects = []
            for index, (obj, mesh) in enumerate(zip(spec.objects, meshes, strict=True)):
                color = object_color(obj, self.config.color_jitter)
                self.objects.append(WorldObject(index + 1, obj.id, obj.category, mesh, color,
                                                self._add_body(mesh, color)))
        except Exception:
            pybullet.disconnect(self.client)
            raise
        body_count = pybullet.getNumBodies(physicsClientId=self.client)
        self.body_instance = np.zeros(body_count + 1, dtype=np.int32)
        """Instance id per pybullet body id + 1 (index 0: pybullet's -1, nothing drawn)."""
        for obj in self.objects:
            self.body_instance[np.array(obj.body_ids) + 1] = obj.instance_id

    @property
    def categories(self) -> list[str]:
        """Category per instance id (index 0: ``""`` for floor, walls and background)."""
        return [""] + [obj.category for obj in self.objects]

    def _add_body(self, mesh: trimesh.Trimesh, color: np.ndarray) -> tuple[int, ...]:
        """Static flat-shaded visual bodies of a world-frame mesh; returns their pybullet ids."""
        faces_per_body = PYBULLET_MAX_VERTICES // 3
        body_ids = []
        for start in range(0, len(mesh.faces), faces_per_body):
            faces = np.asarray(mesh.faces)[start:start + faces_per_body]
            corners = np.asarray(mesh.vertices)[faces].reshape(-1, 3)
            normals = np.repeat(np.asarray(mesh.face_normals)[start:start + faces_per_body], 3, axis=0)
            visual = pybullet.createVisualShape(
                pybullet.GEOM_MESH, vertices=corners.tolist(), indices=list(range(len(corners))),
                normals=normals.tolist(), rgbaColor=[*color.tolist(), 1.0], physicsClientId=self.client)
            body_ids.append(pybullet.createMultiBody(baseMass=0, baseVisualShapeIndex=visual,
                                                     physicsClientId=self.client))
        return tuple(body_ids)

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self.client >= 0:
            pybullet.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _canonical_mesh(obj: SpecObject, catalog: Catalog | None,
                    cache: dict[str, trimesh.Trimesh]) -> trimesh.Trimesh:
    """The object's mesh in its canonical frame, from the catalog or its mesh file (cached by source)."""
    if obj.cad_id is not None:
        if catalog is None:
            raise ValueError(f"object {obj.id} names cad_id {obj.cad_id!r} but no catalog was given")
        key = f"cad:{obj.cad_id}"
        if key not in cache:
            cache[key] = catalog.mesh(obj.cad_id)
    else:
        key = f"file:{obj.mesh}"
        if key not in cache:
            path = Path(str(obj.mesh))
            if not path.is_file():
                raise ValueError(f"object {obj.id}: mesh file {path} not found")
            cache[key] = trimesh.load(path, force="mesh")
    mesh = cache[key]
    if len(mesh.faces) == 0:
        raise ValueError(f"object {obj.id}: its mesh has no faces")
    return mesh
