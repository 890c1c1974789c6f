"""A folder of small meshes in every format ``recompose catalog import`` reads, and its category map.

Five trimesh primitives of distinct shape and size, in categories the shipped networks never saw,
laid out as the importer's users have them: flat files named by model id, and one in a ShapeNet-style
``<model_id>/models/model_normalized.*`` folder.
"""

from __future__ import annotations

from pathlib import Path

import trimesh

PRIMITIVES = {
    "crate_01": ("crate", "crate_01.obj", lambda: trimesh.creation.box(extents=(0.6, 0.4, 0.9)), (0.6, 0.4, 0.9)),
    "barrel_01": ("barrel", "nested/barrel_01/models/model_normalized.ply",
                  lambda: trimesh.creation.cylinder(radius=0.25, height=0.7, sections=32), (0.5, 0.5, 0.7)),
    "ball_01": ("ball", "ball_01.stl", lambda: trimesh.creation.icosphere(radius=0.3), (0.6, 0.6, 0.6)),
    "cone_01": ("cone", "cone_01.off", lambda: trimesh.creation.cone(radius=0.35, height=0.8, sections=32),
                (0.7, 0.7, 0.8)),
    "ring_01": ("ring", "ring_01.glb", lambda: trimesh.creation.annulus(r_min=0.2, r_max=0.4, height=0.15, sections=32),
                (0.8, 0.8, 0.15)),
}
"""Model id -> (category, file under the folder, mesh maker, extents in metres)."""

SYMMETRIES = {"crate_01": "__SYM_ROTATE_UP_2", "barrel_01": "inf", "ball_01": "inf", "cone_01": "inf", "ring_01": "inf"}
"""The map's symmetry column: Scan2CAD's name for the crate, ours for the rest."""


def write_primitives(folder: Path) -> Path:
    """Write the PRIMITIVES under ``folder/meshes`` (meshes placed off-centre, to be centred on import)
    and a CSV category map ``folder/map.csv`` naming them by model id; the map's path."""
    meshes = folder / "meshes"
    for _, relative, make, _ in PRIMITIVES.values():
        path = meshes / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        mesh = make()
        mesh.apply_translation([0.3, -0.2, 0.5])
        mesh.export(path)
    rows = [f"{model_id},{category},{SYMMETRIES[model_id]}" for model_id, (category, *_) in PRIMITIVES.items()]
    category_map = folder / "map.csv"
    category_map.write_text("model_id,category,symmetry\n" + "\n".join(rows) + "\n")
    return category_map
