"""Importing a folder of meshes as a catalog: frames, units, the category map and its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from primitive_meshes import PRIMITIVES, write_primitives

from common.catalog import CATEGORIES, INDEX_FILE, Catalog, untrained_categories, untrained_category_warning
from sim.catalog import ensure_catalog
from sim.catalog.build import held_out_variants
from sim.catalog.imported import ImportConfig, import_catalog, read_category_map


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("import")
    category_map = write_primitives(folder)
    return folder, import_catalog(folder / "meshes", category_map, folder / "catalog", progress=False)


def test_every_mesh_becomes_a_centred_model_of_its_category(imported):
    _, catalog = imported
    assert catalog.origin == "imported" and [m.id for m in catalog.models] == list(PRIMITIVES)
    assert catalog.categories == ["crate", "barrel", "ball", "cone", "ring"]
    for model in catalog.models:
        category, _, _, extents = PRIMITIVES[model.id]
        assert model.category == category and model.family == "imported"
        np.testing.assert_allclose(model.extents, extents, atol=2e-3)  # the 32-gons and the icosphere are a hair in
        bounds = catalog.mesh(model.id).bounds
        np.testing.assert_allclose(bounds[0] + bounds[1], 0.0, atol=1e-6)
    assert catalog.get("crate_01").symmetry == "c2" and catalog.get("ball_01").symmetry == "inf"
    # One model per category: each is its category's held-out variant, as in a procedural build.
    assert held_out_variants(0, "crate", 1) == {0} and {m.split for m in catalog.models} == {"test"}
    assert catalog.verify() == []


def test_the_same_meshes_give_the_same_catalog_hash(imported, tmp_path):
    _, catalog = imported
    category_map = write_primitives(tmp_path)
    again = import_catalog(tmp_path / "meshes", category_map, tmp_path / "catalog", progress=False)
    assert again.hash == catalog.hash


def test_shapenet_axes_and_centimetres_are_turned_into_ours(tmp_path):
    (tmp_path / "meshes").mkdir()
    # A ShapeNet-style model: +y up, 80 cm tall, 40 cm deep along z, its front toward -z (a bump there).
    body = trimesh.creation.box(extents=(50.0, 80.0, 40.0))
    bump = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    bump.apply_translation([0.0, 0.0, -25.0])
    trimesh.util.concatenate([body, bump]).export(tmp_path / "meshes" / "thing.obj")
    (tmp_path / "map.json").write_text(json.dumps({"thing.obj": "cabinet"}))
    catalog = import_catalog(tmp_path / "meshes", tmp_path / "map.json", tmp_path / "catalog",
                             ImportConfig(frame="shapenet", unit_m=0.01), progress=False)
    (model,) = catalog.models
    assert model.id == "thing" and model.category == "cabinet"
    np.testing.assert_allclose(model.extents, [0.5, 0.5, 0.8], atol=1e-6)  # 40 cm + the 10 cm bump deep
    vertices = catalog.mesh("thing").vertices
    assert vertices[:, 1].min() == pytest.approx(-0.25) and vertices[:, 1].max() == pytest.approx(0.25)
    front, back = vertices[vertices[:, 1] < -0.2], vertices[vertices[:, 1] > 0.2]
    assert len(front) and np.abs(front[:, 0]).max() <= 0.05 + 1e-6  # only the 10 cm bump: our front is -y
    assert np.abs(back[:, 0]).max() == pytest.approx(0.25)  # the body's back face
    assert vertices[:, 2].max() == pytest.approx(0.4)  # ShapeNet's +y is our +z


def test_a_json_map_of_rows_with_files_splits_and_families(tmp_path):
    write_primitives(tmp_path)
    rows = [{"file": "meshes/crate_01.obj", "model_id": "box_a", "category": "crate", "split": "train",
             "family": "boxes"},
            {"file": "meshes/cone_01.off", "category": "crate", "symmetry": "c4"}]
    (tmp_path / "rows.json").write_text(json.dumps(rows))
    catalog = import_catalog(tmp_path, tmp_path / "rows.json", tmp_path / "catalog", progress=False)
    assert [(m.id, m.split, m.family, m.symmetry) for m in catalog.models] == [
        ("box_a", "train", "boxes", "none"), ("cone_01", "test", "imported", "c4")]
    assert json.loads((tmp_path / "catalog" / INDEX_FILE).read_text())["models"][0]["params"] == {
        "source": "meshes/crate_01.obj"}


@pytest.mark.parametrize(("csv_text", "message"), [
    ("model_id,category\n", "no rows"),
    ("model_id,kind\ncrate_01,crate\n", "expected a CSV header with 'category'"),
    ("model_id,category,colour\ncrate_01,crate,red\n", r"row 1: unknown columns \['colour'\]"),
    ("model_id,category\ncrate_01,\n", "row 1: no category"),
    ("model_id,category\nnothing_here,crate\n", "row 1: no mesh file for model 'nothing_here'"),
    ("file,category\nmeshes/../../etc/passwd,crate\n", "no mesh file"),
    ("model_id,category,symmetry\ncrate_01,crate,twofold\n", "symmetry: expected one of"),
    ("model_id,category,split\ncrate_01,crate,val\n", "split: expected one of"),
    ("model_id,category\ncrate_01,crate\ncrate_01,crate\n", "row 2: model id 'crate_01' appears twice"),
    ("file,model_id,category\nmeshes/crate_01.obj,../x,crate\n", "model id '../x' must be"),
    ("model_id,category\ncrate_01,crate,extra\n", "more fields than the header"),
])
def test_a_bad_category_map_is_one_clear_error(tmp_path, csv_text, message):
    write_primitives(tmp_path)
    (tmp_path / "bad.csv").write_text(csv_text)
    source = tmp_path / "meshes" if "file," not in csv_text.split("\n")[0] else tmp_path
    with pytest.raises(ValueError, match=message):
        import_catalog(source, tmp_path / "bad.csv", tmp_path / "catalog", progress=False)
    assert not (tmp_path / "catalog").exists()


def test_two_meshes_under_one_model_folder_need_a_file_column(tmp_path):
    write_primitives(tmp_path)
    trimesh.creation.box().export(tmp_path / "meshes" / "nested" / "barrel_01" / "models" / "raw_model.obj")
    (tmp_path / "map.csv").write_text("model_id,category\nbarrel_01,barrel\n")
    with pytest.raises(ValueError, match="2 mesh files .* name it in a 'file' column"):
        read_category_map(tmp_path / "map.csv", tmp_path / "meshes")


@pytest.mark.parametrize(("content", "message"), [(b"not a mesh at all", "not a readable mesh|holds no triangles"),
                                                   (None, "mesh is flat")])
def test_a_bad_mesh_is_one_clear_error_and_leaves_the_catalog_there(tmp_path, content, message):
    before = import_catalog(tmp_path / "meshes", write_primitives(tmp_path), tmp_path / "catalog", progress=False)
    path = tmp_path / "meshes" / "sheet.obj"
    if content is None:
        trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]).export(path)
    else:
        path.write_bytes(content)
    (tmp_path / "map.csv").write_text("model_id,category\ncrate_01,crate\nsheet,sheet\n")
    with pytest.raises(ValueError, match=message):
        import_catalog(tmp_path / "meshes", tmp_path / "map.csv", tmp_path / "catalog", progress=False)
    after = Catalog.load(tmp_path / "catalog")
    assert after.hash == before.hash and after.verify() == [] and not (tmp_path / "catalog" / ".import").exists()


def test_an_imported_catalog_is_never_rebuilt_over(imported):
    _, catalog = imported
    assert ensure_catalog(catalog.root, progress=False).hash == catalog.hash


def test_the_networks_categories_are_said(imported, tiny_catalog):
    _, catalog = imported
    assert untrained_categories(tiny_catalog.categories) == [] and untrained_category_warning(CATEGORIES) == ""
    warning = untrained_category_warning(["chair", *catalog.categories])
    assert untrained_categories(["chair", "crate"]) == ["crate"]
    assert warning.startswith("catalog categories crate, barrel, ball, cone, ring are not among the 14")
    assert "by shape alone" in warning and "chair, table" in warning
    assert Catalog.load(tiny_catalog.root).origin == "procedural"
