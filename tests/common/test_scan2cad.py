"""Scan2CAD's annotation format: the frame change (a hand-checked entry), categories, parsing, a fuzzed reader."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.catalog import CATEGORIES, SYMMETRIES
from common.geometry import quat_to_matrix, yaw_to_quat
from common.scan2cad import (
    CATEGORY_SYNSETS,
    SHAPENET_TO_OURS,
    SYMMETRY_NAMES,
    ScanAnnotation,
    Trs,
    aligned_model,
    category_to_catid,
    catid_to_category,
    export_scan,
    is_annotation,
    parse_annotations,
    placed_pose,
    scan_objects,
    select_scan,
)

HALF = math.sqrt(0.5)
SIN_15, COS_15 = math.sin(math.radians(15)), math.cos(math.radians(15))

CHAIR = {"id": 7, "category": "chair", "cad_id": "chair_001", "translation": [1.0, 2.0, 0.4],
         "rotation": yaw_to_quat(math.radians(30)).tolist(), "scale": [1.2, 0.8, 1.5], "score": 0.9}
"""Our object: a chair yawed 30° about z, scaled (1.2, 0.8, 1.5), its model 0.5 x 0.6 x 0.9 m, c2."""

CHAIR_SCAN2CAD = {"catid_cad": "03001627", "id_cad": "chair_001",
                  "trs": {"translation": [1.0, 0.4, -2.0], "rotation": [SIN_15, 0.0, -COS_15, 0.0],
                          "scale": [1.2, 1.5, 0.8]},
                  "bbox": [0.25, 0.45, 0.3], "center": [0.0, 0.0, 0.0], "sym": "__SYM_ROTATE_UP_2"}
"""The same chair, worked out by hand. The scan's trs W turns (x, y, z) into (x, z, −y): t_w = (1, 0.4,
−2). R_w = W·R_z(30°)·A = R_y(30°)·W·A, and W·A = diag(−1, 1, −1) = R_y(180°), so R_w = R_y(210°):
q = (cos 105°, 0, sin 105°, 0) = (−sin 15°, 0, cos 15°, 0), written with w >= 0. Scales and half
extents swap y and z: s_w = (1.2, 1.5, 0.8), bbox = (0.5, 0.9, 0.6) / 2."""


def _chair_model(cad_id):
    assert cad_id == "chair_001"
    return np.array([0.5, 0.6, 0.9]), "c2"


def _scan(*models, trs=None):
    return {"id_scan": "scene0000_00", "trs": trs or {"translation": [0, 0, 0], "rotation": [HALF, -HALF, 0, 0],
                                                      "scale": [1, 1, 1]},
            "aligned_models": list(models)}


def test_the_hand_checked_entry_exports_to_its_numbers():
    scan = export_scan("scene0000_00", [CHAIR], _chair_model).to_json()
    assert scan["id_scan"] == "scene0000_00" and scan["n_aligned_models"] == 1
    np.testing.assert_allclose(scan["trs"]["rotation"], [HALF, -HALF, 0.0, 0.0], atol=1e-12)
    assert scan["trs"]["translation"] == [0.0, 0.0, 0.0] and scan["trs"]["scale"] == [1.0, 1.0, 1.0]
    written = scan["aligned_models"][0]
    assert {k: written[k] for k in ("catid_cad", "id_cad", "sym")} == {"catid_cad": "03001627", "id_cad": "chair_001",
                                                                       "sym": "__SYM_ROTATE_UP_2"}
    for key in ("bbox", "center"):
        np.testing.assert_allclose(written[key], CHAIR_SCAN2CAD[key], atol=1e-12)
    for key in ("translation", "rotation", "scale"):
        np.testing.assert_allclose(written["trs"][key], CHAIR_SCAN2CAD["trs"][key], atol=1e-12)


def test_the_hand_checked_entry_round_trips_to_1e_6():
    written = json.loads(json.dumps([export_scan("scene0000_00", [CHAIR], _chair_model).to_json()]))
    (back,) = scan_objects(select_scan(parse_annotations(written), None))
    assert (back["category"], back["cad_id"], back["symmetry"]) == ("chair", "chair_001", "c2")
    for key in ("translation", "rotation", "scale"):
        np.testing.assert_allclose(back[key], CHAIR[key], atol=1e-6)
    np.testing.assert_allclose(back["extents"], [0.5, 0.6, 0.9], atol=1e-6)
    (read,) = scan_objects(parse_annotations([_scan(CHAIR_SCAN2CAD)])[0])  # the hand-written numbers read back
    for key in ("translation", "rotation", "scale"):
        np.testing.assert_allclose(read[key], CHAIR[key], atol=1e-6)


def test_shapenet_axes_turn_into_ours():
    # A ShapeNet model's up (+y) is our +z, its front (−z) our front (−y); it is a proper rotation.
    np.testing.assert_array_equal(SHAPENET_TO_OURS @ [0, 1, 0], [0, 0, 1])
    np.testing.assert_array_equal(SHAPENET_TO_OURS @ [0, 0, -1], [0, -1, 0])
    assert np.linalg.det(SHAPENET_TO_OURS) == pytest.approx(1.0)
    np.testing.assert_array_equal(SHAPENET_TO_OURS @ SHAPENET_TO_OURS, np.eye(3))


def test_a_scan_with_its_own_offset_places_the_model_s_points_where_scan2cad_does():
    """Point by point, with Scan2CAD's own composition (SE3.compose_mat4): scan <- world <- CAD."""
    rng = np.random.default_rng(3)
    scan_trs = Trs(translation=np.array([-1.74, -0.68, 1.43]), rotation=np.array([-HALF, HALF, 0.0, 0.0]),
                   scale=np.full(3, 1.3))
    model = aligned_model("sofa", "sofa_004", [0.3, -1.1, 0.45], yaw_to_quat(2.2), [0.9, 1.1, 1.05],
                          [1.8, 0.9, 0.8], "none")
    model.trs.translation = model.trs.translation + [0.2, -0.1, 0.4]  # not a W-frame scan: move the model too
    shapenet_points = rng.uniform(-0.5, 0.5, (20, 3))
    world = (shapenet_points * model.trs.scale) @ quat_to_matrix(model.trs.rotation).T + model.trs.translation
    scan_points = (world - scan_trs.translation) @ quat_to_matrix(scan_trs.rotation) / 1.3
    translation, rotation, scale = placed_pose(model, scan_trs)
    ours = (shapenet_points @ SHAPENET_TO_OURS.T * scale) @ quat_to_matrix(rotation).T + translation
    np.testing.assert_allclose(ours, scan_points, atol=1e-9)


def test_categories_map_both_ways():
    assert CATEGORY_SYNSETS["chair"] == "03001627" and CATEGORY_SYNSETS["trash_bin"] == "02747177"
    assert len(set(CATEGORY_SYNSETS.values())) == len(CATEGORY_SYNSETS)
    for category in CATEGORIES:
        assert catid_to_category(category_to_catid(category)) == category
    assert category_to_catid("toilet") == "recompose:toilet"  # ShapeNet has no toilet synset
    assert category_to_catid("crate") == "recompose:crate"    # nor an imported catalog's names
    assert catid_to_category("02828884") == "shapenet:02828884"  # a synset we do not name (bench)
    assert category_to_catid("shapenet:02828884") == "02828884"
    with pytest.raises(ValueError, match="catid_cad"):
        catid_to_category("")


def test_symmetries_map_to_scan2cad_names():
    assert SYMMETRY_NAMES == {"none": "__SYM_NONE", "c2": "__SYM_ROTATE_UP_2", "c4": "__SYM_ROTATE_UP_4",
                              "inf": "__SYM_ROTATE_UP_INF"}
    assert tuple(SYMMETRY_NAMES) == SYMMETRIES


def test_a_batch_of_random_poses_round_trips():
    rng = np.random.default_rng(11)
    objects = [{"category": str(rng.choice(CATEGORIES)), "cad_id": f"m{i}", "translation": rng.uniform(-5, 5, 3).tolist(),
                "rotation": rng.normal(size=4).tolist(), "scale": rng.uniform(0.5, 2, 3).tolist()}
               for i in range(50)]
    scan = export_scan("s", objects, lambda cad_id: (np.array([0.4, 0.5, 0.6]), "none"))
    for original, back in zip(objects, scan_objects(parse_annotations([scan.to_json()])[0]), strict=True):
        np.testing.assert_allclose(back["translation"], original["translation"], atol=1e-9)
        np.testing.assert_allclose(quat_to_matrix(back["rotation"]), quat_to_matrix(original["rotation"]), atol=1e-9)
        np.testing.assert_allclose(back["scale"], original["scale"], atol=1e-9)
        assert back["category"] == original["category"]


def test_export_needs_a_catalog_model_for_every_object():
    with pytest.raises(ValueError, match=r"objects\[0\].*cad_id"):
        export_scan("s", [{"category": "chair", "mesh": "chair.obj", "translation": [0, 0, 0]}], _chair_model)

    def unknown(cad_id):
        raise KeyError(f"no catalog model {cad_id!r}")

    with pytest.raises(ValueError, match=r"objects\[0\]: no catalog model 'chair_001'"):
        export_scan("s", [CHAIR], unknown)


def test_select_scan_names_what_is_there():
    scans = parse_annotations([_scan(CHAIR_SCAN2CAD), {**_scan(), "id_scan": "scene0001_00"}])
    assert select_scan(scans, "scene0001_00").id_scan == "scene0001_00"
    with pytest.raises(ValueError, match="holds 2 scans .*--scan"):
        select_scan(scans, None)
    with pytest.raises(ValueError, match="no scan 'nope'"):
        select_scan(scans, "nope")


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda d: d.clear(), "non-empty list of scans"),
    (lambda d: d[0].pop("id_scan"), r"scan2cad\[0\]\.id_scan: expected a non-empty string"),
    (lambda d: d[0]["trs"].update(scale=[1, 2, 1]), r"scan2cad\[0\]\.trs\.scale: expected a uniform scale"),
    (lambda d: d[0].update(aligned_models={}), r"aligned_models: expected a list"),
    (lambda d: d[0]["aligned_models"][0]["trs"].update(rotation=[0, 0, 0, 0]), r"\[0\]\.trs\.rotation: expected a quaternion"),
    (lambda d: d[0]["aligned_models"][0]["trs"].update(scale=[1, -1, 1]), r"\[0\]\.trs\.scale: expected positive"),
    (lambda d: d[0]["aligned_models"][0].update(bbox=[0.1, float("nan"), 0.1]), r"\[0\]\.bbox: expected 3 finite"),
    (lambda d: d[0]["aligned_models"][0].update(sym="__SYM_ROTATE_UZ_2"), r"\[0\]\.sym: expected one of __SYM_NONE"),
    (lambda d: d[0]["aligned_models"][0].update(catid_cad=3001627), r"\[0\]\.catid_cad: expected a non-empty string"),
    (lambda d: d.append(copy.deepcopy(d[0])), r"scan2cad\[1\]\.id_scan: 'scene0000_00' appears twice"),
])
def test_malformed_annotations_are_one_clear_error(mutate, message):
    document = [_scan(copy.deepcopy(CHAIR_SCAN2CAD))]
    mutate(document)
    with pytest.raises(ValueError, match=message):
        parse_annotations(document)


def test_is_annotation_looks_at_the_shape_only():
    assert is_annotation([_scan()]) and is_annotation(_scan())
    assert not is_annotation([]) and not is_annotation({"objects": []}) and not is_annotation([{"objects": []}])


_KEYS = st.sampled_from(["id_scan", "trs", "aligned_models", "translation", "rotation", "scale", "bbox", "center",
                         "sym", "catid_cad", "id_cad", "x"])
_JSON = st.recursive(st.none() | st.booleans() | st.integers(-10, 10) | st.floats(allow_nan=True, allow_infinity=True)
                     | st.sampled_from([1e308, -1e308, 1e-320, 0.0])
                     | st.text(max_size=5) | st.sampled_from(list(SYMMETRY_NAMES.values())),
                     lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_KEYS, inner, max_size=5),
                     max_leaves=20)


@settings(max_examples=150, deadline=1000)
@given(_JSON)
def test_any_json_is_parsed_or_refused_with_a_value_error(data):
    try:
        scans = parse_annotations(data)
    except ValueError:
        return
    for scan in scans:
        scan_objects(scan)


@settings(max_examples=150, deadline=1000)
@given(st.lists(st.sampled_from(["trs", "aligned_models", 0, "translation", "rotation", "scale", "bbox", "sym",
                                 "id_cad", "center"]), min_size=1, max_size=4), _JSON)
def test_a_valid_annotation_with_one_part_replaced_is_parsed_or_refused(path, replacement):
    document = [_scan(copy.deepcopy(CHAIR_SCAN2CAD))]
    node = document[0]
    for key in path[:-1]:
        child = node[key] if isinstance(node, dict) and key in node else (
            node[key] if isinstance(node, list) and isinstance(key, int) and key < len(node) else None)
        if child is None or not isinstance(child, (dict, list)):
            break
        node = child
    if isinstance(node, dict) and isinstance(path[-1], str):
        node[path[-1]] = replacement
    try:
        scans = parse_annotations(document)
    except ValueError:
        return
    assert isinstance(scan_objects(scans[0]), list)


def test_scan_annotation_to_json_is_the_schema():
    scan = ScanAnnotation("s", Trs(np.zeros(3), np.array([1.0, 0, 0, 0]), np.ones(3)),
                          [aligned_model("lamp", "lamp_000", [0, 0, 1], yaw_to_quat(0.0), [1, 1, 1], [0.3, 0.3, 1.5],
                                         "inf")])
    written = scan.to_json()
    assert set(written) == {"id_scan", "trs", "n_aligned_models", "aligned_models"}
    assert set(written["aligned_models"][0]) == {"catid_cad", "id_cad", "trs", "bbox", "center", "sym"}
    assert written["aligned_models"][0]["catid_cad"] == "03636649"
    # Unturned in our world, a model stands in Scan2CAD's world turned half about y: W·A = diag(−1, 1, −1).
    np.testing.assert_allclose(quat_to_matrix(written["aligned_models"][0]["trs"]["rotation"]), np.diag([-1.0, 1.0, -1.0]),
                               atol=1e-12)
