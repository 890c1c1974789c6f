"""The recorder's scene outputs (docs/conventions.md): ``recomposition.json`` and ``scene.glb``.

``recomposition.json`` is Scan2CAD-like: ``{"layout": {"floor": [[x, y], ...], "floor_z": z,
"walls": [{"p0": [x, y], "p1": [x, y], "height": h}]}, "objects": [{"id", "category", "cad_id",
"translation": [3], "rotation": [w, x, y, z], "scale": [3], "score"}]}``. The per-iteration lines
of ``recompositions.jsonl`` carry the same keys plus ``iteration``, ``scan``, ``stamp`` and each
object's ``obb`` (for plots of accuracy versus views).

``scene.glb`` holds the layout (the floor polygon as a thin slab, each wall as a box) and every
placed catalog model, R·(s ⊙ x) + t. One root node, ``room``, carries the turn from the room's
z-up frame to glTF's y-up (:data:`Z_UP_TO_Y_UP`); its children are named ``floor``, ``wall_<i>``
and ``object_<id>`` and hold room coordinates. Each category has one material, named after it,
whose colour is :func:`category_colour` (``floor`` and ``wall`` have their own), so any glTF viewer
shows the colours of ``topdown.png`` and the live viewer. ``deploy/glb_check.py`` loads the file in
three.js and checks it stands up.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from common.catalog import CATEGORIES, Catalog
from common.geometry import TURN_Z_UP_TO_Y_UP, make_pose, quat_to_matrix
from common.messages import Layout, PlacedObject, Recomposition, Wall
from common.obb import OBB

FLOOR_THICKNESS_M = 0.02
WALL_THICKNESS_M = 0.05
FLOOR_COLOUR = np.array([210, 200, 185, 255], dtype=np.uint8)
"""sRGB(A) of the floor slab."""
WALL_COLOUR = np.array([235, 235, 235, 255], dtype=np.uint8)
"""sRGB(A) of the walls."""
ROOT_NODE = "room"
"""The glTF root node's name: it holds :data:`Z_UP_TO_Y_UP`, every other node is its child."""
Z_UP_TO_Y_UP = make_pose(TURN_Z_UP_TO_Y_UP, np.zeros(3))
"""The root transform from the room's frame (z up) to glTF's (y up): (x, y, z) -> (x, z, -y), a
rotation of -90° about x, so a viewer shows the floor level and the room's +y as glTF's -z."""


def layout_json(layout: Layout) -> dict[str, Any]:
    return {"floor": np.asarray(layout.floor, dtype=float).tolist(), "floor_z": float(layout.floor_z),
            "walls": [{"p0": np.asarray(w.p0, dtype=float).tolist(), "p1": np.asarray(w.p1, dtype=float).tolist(),
                       "height": float(w.height)} for w in layout.walls]}


def object_json(placed: PlacedObject) -> dict[str, Any]:
    return {"id": int(placed.id), "category": placed.category, "cad_id": placed.cad_id,
            "translation": np.asarray(placed.translation, dtype=float).tolist(),
            "rotation": np.asarray(placed.rotation, dtype=float).tolist(),
            "scale": np.asarray(placed.scale, dtype=float).tolist(), "score": float(placed.score)}


def obb_json(box: OBB) -> dict[str, Any]:
    return {"center": np.asarray(box.center, dtype=float).tolist(),
            "rotation": np.asarray(box.rotation, dtype=float).tolist(),
            "extents": np.asarray(box.extents, dtype=float).tolist()}


def recomposition_json(recomposition: Recomposition) -> dict[str, Any]:
    """The recomposition.json form of a recomposition (docs/conventions.md; exactly its keys)."""
    return {"layout": layout_json(recomposition.layout), "objects": [object_json(o) for o in recomposition.objects]}


def iteration_json(recomposition: Recomposition) -> dict[str, Any]:
    """One line of recompositions.jsonl."""
    record = recomposition_json(recomposition)
    for item, placed in zip(record["objects"], recomposition.objects, strict=True):
        item["obb"] = obb_json(placed.obb)
    return {"iteration": int(recomposition.iteration), "scan": recomposition.header.scan,
            "stamp": float(recomposition.header.stamp), **record}


def recomposition_from_json(record: dict[str, Any]) -> Recomposition:
    """A Recomposition back from a recompositions.jsonl line (relations are not kept there)."""
    layout = record["layout"]
    walls = [Wall(p0=np.asarray(w["p0"], dtype=float), p1=np.asarray(w["p1"], dtype=float), height=float(w["height"]))
             for w in layout["walls"]]
    objects = [PlacedObject(id=int(o["id"]), category=o["category"], cad_id=o["cad_id"],
                            translation=np.asarray(o["translation"], dtype=float),
                            rotation=np.asarray(o["rotation"], dtype=float), scale=np.asarray(o["scale"], dtype=float),
                            score=float(o["score"]),
                            obb=OBB(center=np.asarray(o["obb"]["center"], dtype=float),
                                    rotation=np.asarray(o["obb"]["rotation"], dtype=float),
                                    extents=np.asarray(o["obb"]["extents"], dtype=float)))
               for o in record["objects"]]
    return Recomposition(iteration=int(record["iteration"]), objects=objects,
                         layout=Layout(floor=np.asarray(layout["floor"], dtype=float).reshape(-1, 2),
                                       floor_z=float(layout["floor_z"]), walls=walls))


def category_colour(category: str) -> np.ndarray:
    """RGBA uint8 (4,) of a category: evenly spaced hues in catalog order, grey when unknown."""
    import colorsys

    if category not in CATEGORIES:
        return np.array([150, 150, 150, 255], dtype=np.uint8)
    hue = CATEGORIES.index(category) / len(CATEGORIES)
    red, green, blue = colorsys.hsv_to_rgb(hue, 0.65, 0.9)
    return np.array([red * 255, green * 255, blue * 255, 255], dtype=np.uint8)


def srgb_to_linear(colour: np.ndarray) -> np.ndarray:
    """Linear RGBA floats (4,) in [0, 1] of an sRGB(A) uint8 colour (4,): glTF's ``baseColorFactor``
    is linear (glTF 2.0 §3.9.2), so a viewer shows ``colour`` only once it is converted (IEC 61966-2-1;
    alpha stays linear)."""
    colour = np.asarray(colour)
    if colour.shape != (4,):
        raise ValueError(f"expected an RGBA colour (4,), got {colour.shape}")
    encoded = colour.astype(float) / 255
    linear = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    return np.append(linear[:3], encoded[3])


def _material(name: str, colour: np.ndarray):
    """A matte, non-metallic glTF material named ``name`` that shows the sRGB(A) uint8 ``colour``
    (glTF's default metallic factor is 1, which renders dark without an environment map). Equal
    materials are written once, so the objects of a category share theirs."""
    from trimesh.visual.material import PBRMaterial

    return PBRMaterial(name=name, baseColorFactor=srgb_to_linear(colour), metallicFactor=0.0, roughnessFactor=0.9)


def _painted(mesh, name: str, colour: np.ndarray):
    """``mesh`` with :func:`_material` as its only visual (no vertex colours)."""
    from trimesh.visual import TextureVisuals

    mesh.visual = TextureVisuals(material=_material(name, colour))
    return mesh


def _box_mesh(center: np.ndarray, yaw_direction: np.ndarray, extents: np.ndarray):
    import trimesh

    direction = yaw_direction / np.linalg.norm(yaw_direction)
    rotation = np.array([[direction[0], -direction[1], 0.0], [direction[1], direction[0], 0.0], [0.0, 0.0, 1.0]])
    return trimesh.creation.box(extents=extents, transform=make_pose(rotation, center))


def scene_glb(recomposition: Recomposition, catalog: Catalog | None) -> bytes:
    """The GLB bytes of a recomposition's layout and placed models, y-up as glTF 2.0 requires
    (the scene is built in the room's z-up frame under a root node that :data:`Z_UP_TO_Y_UP` turns),
    one material per category.

    A model missing from the catalog (or no catalog) is drawn as its fitted box, so every object
    of the recomposition is in the scene. A scan that ended before its first recomposition gets a
    valid GLB holding the root node alone.
    """
    import shapely
    import trimesh
    from trimesh.exchange.gltf import export_glb

    scene = trimesh.Scene()
    scene.graph.update(frame_from=scene.graph.base_frame, frame_to=ROOT_NODE, matrix=Z_UP_TO_Y_UP)
    layout = recomposition.layout
    if len(layout.floor) >= 3:
        floor = trimesh.creation.extrude_polygon(shapely.Polygon(np.asarray(layout.floor)), FLOOR_THICKNESS_M)
        floor.apply_translation([0.0, 0.0, layout.floor_z - FLOOR_THICKNESS_M])
        scene.add_geometry(_painted(floor, "floor", FLOOR_COLOUR), node_name="floor", geom_name="floor",
                           parent_node_name=ROOT_NODE)
    for index, wall in enumerate(layout.walls):
        along = np.asarray(wall.p1) - np.asarray(wall.p0)
        if np.linalg.norm(along) < 1e-6:
            continue
        middle = (np.asarray(wall.p0) + np.asarray(wall.p1)) / 2
        mesh = _box_mesh(np.array([middle[0], middle[1], layout.floor_z + wall.height / 2]), along,
                         np.array([np.linalg.norm(along), WALL_THICKNESS_M, wall.height]))
        scene.add_geometry(_painted(mesh, "wall", WALL_COLOUR), node_name=f"wall_{index}", geom_name=f"wall_{index}",
                           parent_node_name=ROOT_NODE)
    for placed in recomposition.objects:
        try:
            mesh = catalog.mesh(placed.cad_id) if catalog is not None else None
        except KeyError:
            mesh = None
        if mesh is None:
            box = placed.obb
            mesh = trimesh.creation.box(extents=box.extents, transform=make_pose(box.matrix, box.center))
        else:
            mesh.vertices = (np.asarray(mesh.vertices) * placed.scale) @ quat_to_matrix(placed.rotation).T \
                + placed.translation
        scene.add_geometry(_painted(mesh, placed.category, category_colour(placed.category)),
                           node_name=f"object_{placed.id}", geom_name=f"object_{placed.id}", parent_node_name=ROOT_NODE)
    return export_glb(scene)  # what scene.export(file_type="glb") runs, minus its refusal of an empty scene


def recomposition_file(recomposition: Recomposition) -> bytes:
    """The bytes of recomposition.json."""
    return json.dumps(recomposition_json(recomposition), indent=1).encode()
