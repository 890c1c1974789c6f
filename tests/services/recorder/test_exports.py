"""recomposition.json (docs/conventions.md), recompositions.jsonl lines, scene.glb and topdown.png."""

from __future__ import annotations

import io
import json
import struct

import numpy as np
import pytest
import trimesh
from planner_rooms import room_grid, room_layout

from common.geometry import yaw_to_quat
from common.messages import NavGoal, PlacedObject, Recomposition, RobotPose, ViewDone
from common.obb import OBB
from services.recorder.exports import (
    FLOOR_THICKNESS_M,
    ROOT_NODE,
    WALL_THICKNESS_M,
    Z_UP_TO_Y_UP,
    category_colour,
    iteration_json,
    recomposition_file,
    recomposition_from_json,
    recomposition_json,
    scene_glb,
    srgb_to_linear,
)
from services.recorder.topdown import topdown_png


def _recomposition(catalog):
    chair = catalog.of_category("chair")[0]
    table = catalog.of_category("table")[0]
    objects = [
        PlacedObject(id=3, category="chair", cad_id=chair.id, translation=np.array([1.0, 1.0, chair.extents[2] / 2]),
                     rotation=yaw_to_quat(0.5), scale=np.ones(3), score=0.8,
                     obb=OBB.from_yaw([1.0, 1.0, chair.extents[2] / 2], 0.5, chair.extents)),
        PlacedObject(id=9, category="table", cad_id=table.id, translation=np.array([2.5, 2.0, table.extents[2] / 2]),
                     rotation=np.array([1.0, 0, 0, 0]), scale=np.array([1.2, 1.0, 1.0]), score=0.6,
                     obb=OBB.from_yaw([2.5, 2.0, table.extents[2] / 2], 0.0, np.array(table.extents) * [1.2, 1, 1])),
        PlacedObject(id=11, category="lamp", cad_id="not_in_catalog", translation=np.array([3.5, 0.5, 0.3]),
                     obb=OBB.from_yaw([3.5, 0.5, 0.3], 0.0, [0.3, 0.3, 0.6])),
    ]
    recomposition = Recomposition(iteration=4, layout=room_layout(4.0, 3.0), objects=objects)
    return recomposition.stamped("r1", "scan-a", 7)


def test_recomposition_json_has_exactly_the_design_keys(tiny_catalog):
    data = json.loads(recomposition_file(_recomposition(tiny_catalog)))
    assert set(data) == {"layout", "objects"}
    assert set(data["layout"]) == {"floor", "floor_z", "walls"}
    assert data["layout"]["floor"][2] == [4.0, 3.0] and len(data["layout"]["walls"]) == 4
    assert set(data["layout"]["walls"][0]) == {"p0", "p1", "height"}
    assert [set(o) for o in data["objects"]] == [{"id", "category", "cad_id", "translation", "rotation", "scale", "score"}] * 3
    assert data["objects"][1]["scale"] == [1.2, 1.0, 1.0] and data["objects"][0]["score"] == 0.8


def test_iteration_lines_round_trip(tiny_catalog):
    recomposition = _recomposition(tiny_catalog)
    line = json.loads(json.dumps(iteration_json(recomposition)))
    assert line["iteration"] == 4 and line["scan"] == "scan-a" and "obb" in line["objects"][0]
    back = recomposition_from_json(line)
    assert recomposition_json(back) == recomposition_json(recomposition)
    assert np.allclose(back.objects[0].obb.center, recomposition.objects[0].obb.center)


def test_glb_loads_back_with_every_object(tiny_catalog):
    recomposition = _recomposition(tiny_catalog)
    scene = trimesh.load(io.BytesIO(scene_glb(recomposition, tiny_catalog)), file_type="glb")
    names = set(scene.graph.nodes_geometry)
    assert {n for n in names if n.startswith("object_")} == {"object_3", "object_9", "object_11"}
    assert "floor" in names and sum(n.startswith("wall_") for n in names) == 4
    chair = scene.geometry[scene.graph["object_3"][1]]
    chair_world = trimesh.transform_points(chair.vertices, scene.graph["object_3"][0])
    assert np.allclose(chair_world.mean(axis=0)[[0, 2]], [1.0, -1.0], atol=0.15)  # glTF's (x, -z) is the room's (x, y)
    assert chair.visual.material.name == "chair"
    table = scene.geometry[scene.graph["object_9"][1]]
    expected = np.array(tiny_catalog.get(recomposition.objects[1].cad_id).extents) * [1.2, 1.0, 1.0]
    assert np.allclose(table.extents, expected, atol=1e-3)
    without_catalog = trimesh.load(io.BytesIO(scene_glb(recomposition, None)), file_type="glb")
    assert sum(n.startswith("object_") for n in without_catalog.graph.nodes_geometry) == 3


def test_glb_is_y_up_with_the_floor_level_and_the_walls_standing_along_y(tiny_catalog):
    recomposition = _recomposition(tiny_catalog)
    scene = trimesh.load(io.BytesIO(scene_glb(recomposition, tiny_catalog)), file_type="glb")
    (x0, y0, z0), (x1, y1, z1) = scene.bounds
    height = max(wall.height for wall in recomposition.layout.walls)
    assert y1 - y0 == pytest.approx(height + FLOOR_THICKNESS_M, abs=1e-6)  # floor underside to wall tops
    assert (x0, x1) == pytest.approx((-WALL_THICKNESS_M / 2, 4.0 + WALL_THICKNESS_M / 2), abs=1e-6)
    assert (-z1, -z0) == pytest.approx((-WALL_THICKNESS_M / 2, 3.0 + WALL_THICKNESS_M / 2), abs=1e-6)
    floor = scene.geometry[scene.graph["floor"][1]]
    floor_world = trimesh.transform_points(floor.vertices, scene.graph["floor"][0])
    assert np.ptp(floor_world[:, 1]) == pytest.approx(FLOOR_THICKNESS_M)  # level: thin along y only
    table = scene.geometry[scene.graph["object_9"][1]]
    table_world = trimesh.transform_points(table.vertices, scene.graph["object_9"][0])
    assert table_world[:, 1].min() == pytest.approx(0.0, abs=0.02)  # stands on the floor, not beside it


def _gltf_json(glb: bytes) -> dict:
    """The JSON chunk of a GLB (glTF 2.0 §4.4: a 12-byte header, then the chunk's length and type)."""
    length, kind = struct.unpack("<I4s", glb[12:20])
    assert glb[:4] == b"glTF" and kind == b"JSON"
    return json.loads(glb[20:20 + length])


def test_glb_has_one_root_turning_the_room_y_up_and_one_material_per_category(tiny_catalog):
    recomposition = _recomposition(tiny_catalog)
    recomposition.objects.append(PlacedObject(id=12, category="chair", cad_id="not_in_catalog",
                                              translation=np.array([0.5, 2.5, 0.4]),
                                              obb=OBB.from_yaw([0.5, 2.5, 0.4], 0.0, [0.4, 0.4, 0.8])))
    gltf = _gltf_json(scene_glb(recomposition, tiny_catalog))
    nodes = gltf["nodes"]
    (root,) = gltf["scenes"][gltf["scene"]]["nodes"]
    assert nodes[root]["name"] == "room"
    assert np.allclose(np.reshape(nodes[root]["matrix"], (4, 4)).T, Z_UP_TO_Y_UP)  # glTF matrices are column-major
    children = {nodes[i]["name"]: nodes[i] for i in nodes[root]["children"]}
    assert set(children) == {"floor", "wall_0", "wall_1", "wall_2", "wall_3", "object_3", "object_9", "object_11",
                             "object_12"}
    assert not any({"matrix", "rotation", "translation", "scale"} & set(node) for node in children.values())
    materials = gltf["materials"]
    assert sorted(m["name"] for m in materials) == ["chair", "floor", "lamp", "table", "wall"]

    def material_of(name):
        (primitive,) = gltf["meshes"][children[name]["mesh"]]["primitives"]
        assert "COLOR_0" not in primitive["attributes"]  # the material alone colours it
        return materials[primitive["material"]]

    assert material_of("object_3") is material_of("object_12")  # the two chairs share the chair's material
    for name, category in [("object_3", "chair"), ("object_9", "table"), ("object_11", "lamp")]:
        pbr = material_of(name)["pbrMetallicRoughness"]
        assert material_of(name)["name"] == category and pbr["metallicFactor"] == 0.0
        assert np.allclose(pbr["baseColorFactor"], srgb_to_linear(category_colour(category)), atol=1 / 255)


def test_a_scan_with_no_recomposition_still_gets_a_valid_glb():
    scene = trimesh.load(io.BytesIO(scene_glb(Recomposition(), None)), file_type="glb")
    assert len(scene.geometry) == 0 and ROOT_NODE in scene.graph.nodes


def test_srgb_to_linear_matches_the_standard():
    assert np.allclose(srgb_to_linear(np.array([0, 255, 10, 128], dtype=np.uint8)),
                       [0.0, 1.0, 10 / 255 / 12.92, 128 / 255])
    assert srgb_to_linear(np.array([188, 188, 188, 255]))[0] == pytest.approx(0.5, abs=0.003)  # sRGB 188 is half light
    with pytest.raises(ValueError, match=r"\(4,\)"):
        srgb_to_linear(np.array([1, 2, 3]))


def test_topdown_is_a_png(tiny_catalog):
    grid = room_grid(4.0, 3.0, known=lambda xy: xy[:, 0] < 2.0)
    views = [ViewDone(iteration=i, pose=RobotPose(0.5 + i, 0.5, 0.3)) for i in range(3)]
    goals = [NavGoal(iteration=i, path=np.array([[0.5 + i - 1, 0.5], [0.5 + i, 0.5]])) for i in range(1, 3)]
    png = topdown_png(grid, _recomposition(tiny_catalog), goals, views)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert topdown_png(None, None, [], [])[:4] == b"\x89PNG"
