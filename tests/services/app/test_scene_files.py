"""Telling recomposition.json, SceneSpec and Scan2CAD files apart, and refusing the rest with one clear error."""

from __future__ import annotations

import json
import tempfile
from functools import cache
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.app.scene_files import (
    aligned_objects,
    default_metrics,
    detect_format,
    load_scene_file,
    scan2cad_export,
)
from sim.model_geometry import ModelGeometry
from sim.rooms import generate_room

SCAN = {"id_scan": "s", "trs": {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "scale": [1, 1, 1]},
        "aligned_models": []}


@pytest.fixture(scope="module")
def room(tiny_catalog, tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene_files")
    generate_room(1_000_006, tiny_catalog, split="train").save(folder / "scene_spec.json")
    return folder


def test_formats_are_told_apart_by_content():
    assert detect_format({"layout": {}, "objects": []}) == "recomposition"
    assert detect_format({"version": 1, "floor": [], "objects": []}) == "scene_spec"
    assert detect_format([SCAN]) == "scan2cad" and detect_format(SCAN) == "scan2cad"
    for other in ({}, [], [{"objects": []}], {"objects": {}}, "text", 3):
        with pytest.raises(ValueError, match="expected a recomposition.json .* or a Scan2CAD annotation"):
            detect_format(other)


def test_each_format_loads_into_objects_in_our_frame(room, tiny_catalog, tmp_path):
    spec = load_scene_file(room / "scene_spec.json")
    assert spec.format == "scene_spec" and spec.spec is not None and len(spec.objects) == len(spec.spec.objects)
    (tmp_path / "recomposition.json").write_text(json.dumps({"objects": spec.objects}))
    assert load_scene_file(tmp_path / "recomposition.json").objects == spec.objects
    (tmp_path / "s2c.json").write_text(json.dumps(scan2cad_export(spec, tiny_catalog, "scene0001_00")))
    scan = load_scene_file(tmp_path / "s2c.json")
    assert scan.format == "scan2cad" and [o["cad_id"] for o in scan.objects] == [o["cad_id"] for o in spec.objects]
    assert {"extents", "symmetry"} <= set(scan.objects[0])


@pytest.mark.parametrize(("content", "message"), [
    (b"{not json", "not a readable JSON file"),
    (b"\xff\xfe\x00", "not a readable JSON file"),
    (json.dumps({"version": 1, "floor": [[0, 0]], "objects": []}).encode(), "a polygon needs >= 3 vertices"),
    (json.dumps({"version": 1, "floor": [[0, 0], [2, 0], [0, 2]], "objects": [], "robot_start": [0, 0]}).encode(),
     r"robot_start: expected \{x, y, yaw\}"),
    (json.dumps({"version": 1, "floor": [[0, 0], [2, 0], [0, 2]],
                 "objects": [{"id": "a", "mesh": 3, "translation": [0, 0, 0]}]}).encode(), "must be a string"),
    (json.dumps([SCAN, {**SCAN, "id_scan": "t"}]).encode(), "holds 2 scans"),
    (json.dumps([{**SCAN, "aligned_models": [{"catid_cad": "03001627"}]}]).encode(),
     r"aligned_models\[0\]\.bbox: expected 3 finite numbers"),
])
def test_malformed_files_are_one_clear_error_naming_the_file(tmp_path, content, message):
    path = tmp_path / "file.json"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message) as raised:
        load_scene_file(path)
    assert str(raised.value).startswith(str(path))


def test_a_model_the_catalog_lacks_is_named(room, tiny_catalog, tmp_path):
    spec = load_scene_file(room / "scene_spec.json")
    objects = [dict(o) for o in spec.objects]
    objects[1]["cad_id"] = "chair_999"
    (tmp_path / "recomposition.json").write_text(json.dumps({"objects": objects}))
    prediction = load_scene_file(tmp_path / "recomposition.json")
    with pytest.raises(ValueError, match=r"objects\[1\]: model 'chair_999' is not in the catalog"):
        default_metrics(prediction, spec, ModelGeometry(tiny_catalog))
    with pytest.raises(ValueError, match=r"objects\[1\]: model 'chair_999' is not in the catalog"):
        aligned_objects(prediction, lambda: ModelGeometry(tiny_catalog))


_VALUES = st.recursive(st.none() | st.booleans() | st.integers(-3, 3) | st.floats() | st.text(max_size=4),
                       lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
                           st.sampled_from(["objects", "cad_id", "mesh", "translation", "rotation", "scale", "id",
                                            "category", "version", "floor", "aligned_models", "id_scan", "trs"]),
                           inner, max_size=4), max_leaves=15)


@settings(max_examples=60, deadline=2000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(document=st.one_of(_VALUES, st.fixed_dictionaries({"objects": st.lists(_VALUES, max_size=3)}),
                          st.fixed_dictionaries({"version": st.just(1), "floor": st.just([[0, 0], [2, 0], [0, 2]]),
                                                 "objects": st.lists(_VALUES, max_size=3), "robot_start": _VALUES})))
def test_any_json_file_loads_and_scores_or_is_refused_with_a_value_error(tiny_catalog, document):
    geometry = cache(lambda: ModelGeometry(tiny_catalog))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "file.json"
        path.write_text(json.dumps(document))
        try:
            aligned_objects(load_scene_file(path), geometry)
        except ValueError:
            pass
