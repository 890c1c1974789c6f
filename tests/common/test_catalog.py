"""Tests of common/catalog.py: symmetry yaws, confusable categories, the default directory,
reading a catalog (a hand-written one holding a known box, and the built tiny catalog), and the
catalog's identity (mesh digests, the content hash, verifying the files)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from common.catalog import (
    CATEGORIES,
    INDEX_FILE,
    INDEX_VERSION,
    MESH_GRID_M,
    Catalog,
    CatalogNotFound,
    CatalogOutdated,
    ModelInfo,
    content_hash,
    default_catalog_dir,
    installed_hash,
    mesh_digest,
    symmetry_yaws,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def box_catalog(tmp_path: Path) -> Catalog:
    """A hand-written catalog: one 0.4 x 0.6 x 0.8 m box (train) and one 1 x 1 x 0.5 m box (test)."""
    (tmp_path / "meshes").mkdir()
    models = []
    for model_id, size, split, symmetry in (("table_000", (0.4, 0.6, 0.8), "train", "c2"),
                                            ("table_001", (1.0, 1.0, 0.5), "test", "c4")):
        trimesh.creation.box(extents=size).export(tmp_path / "meshes" / f"{model_id}.ply")
        models.append({"id": model_id, "category": "table", "family": "box", "extents": list(size),
                       "symmetry": symmetry, "split": split, "mesh": f"meshes/{model_id}.ply"})
    index = {"version": INDEX_VERSION, "hash": "feedfacefeedface", "categories": ["table"], "models": models}
    (tmp_path / INDEX_FILE).write_text(json.dumps(index))
    return Catalog.load(tmp_path)


def test_symmetry_yaws():
    np.testing.assert_allclose(symmetry_yaws("none"), [0.0])
    np.testing.assert_allclose(symmetry_yaws("c2"), [0.0, np.pi])
    np.testing.assert_allclose(symmetry_yaws("c4"), [0.0, np.pi / 2, np.pi, 3 * np.pi / 2])
    continuous = symmetry_yaws("inf", n_continuous=36)
    assert continuous.shape == (36,) and continuous[0] == 0.0
    np.testing.assert_allclose(np.diff(continuous), np.radians(10.0))
    with pytest.raises(ValueError, match="symmetry"):
        symmetry_yaws("c3")
    with pytest.raises(ValueError, match="n_continuous"):
        symmetry_yaws("inf", n_continuous=0)


def test_default_catalog_dir(monkeypatch, tmp_path):
    monkeypatch.delenv("RECOMPOSE_CATALOG", raising=False)
    monkeypatch.delenv("RECOMPOSE_CACHE", raising=False)
    assert default_catalog_dir() == Path.home() / ".cache" / "recompose" / "catalog"
    monkeypatch.setenv("RECOMPOSE_CACHE", str(tmp_path / "cache"))
    assert default_catalog_dir() == tmp_path / "cache" / "catalog"
    monkeypatch.setenv("RECOMPOSE_CATALOG", str(tmp_path / "mine"))
    assert default_catalog_dir() == tmp_path / "mine"


def test_missing_catalog_says_how_to_build_one(tmp_path):
    with pytest.raises(CatalogNotFound, match="recompose catalog build"):
        Catalog.load(tmp_path / "nowhere")
    assert issubclass(CatalogNotFound, FileNotFoundError)


def test_load_get_and_of_category(box_catalog, tmp_path):
    assert box_catalog.hash == "feedfacefeedface" and box_catalog.categories == ["table"]
    model = box_catalog.get("table_000")
    assert model == ModelInfo("table_000", "table", "box", (0.4, 0.6, 0.8), "c2", "train", tmp_path / "meshes" / "table_000.ply")
    with pytest.raises(KeyError):
        box_catalog.get("table_999")
    assert [m.id for m in box_catalog.of_category("table")] == ["table_000", "table_001"]
    assert [m.id for m in box_catalog.of_category("table", split="test")] == ["table_001"]
    assert box_catalog.of_category("sofa") == []
    with pytest.raises(ValueError, match="split"):
        box_catalog.of_category("table", split="val")


def test_mesh_is_a_private_copy(box_catalog):
    mesh = box_catalog.mesh("table_000")
    np.testing.assert_allclose(mesh.extents, [0.4, 0.6, 0.8])
    mesh.apply_translation([5.0, 0.0, 0.0])
    np.testing.assert_allclose(box_catalog.mesh("table_000").bounds.mean(axis=0), [0.0, 0.0, 0.0], atol=1e-9)


def test_surface_points_lie_on_the_surface_and_repeat(box_catalog):
    points = box_catalog.surface_points("table_000", n=5000, seed=3)
    assert points.shape == (5000, 3) and not points.flags.writeable
    half = np.array([0.2, 0.3, 0.4])
    on_a_face = np.isclose(np.abs(points), half, atol=1e-6).any(axis=1)
    assert on_a_face.all() and np.all(np.abs(points) <= half + 1e-6)
    # Faces are sampled by area: the two 0.4 x 0.6 faces hold 0.48 / 2.08 of the area.
    top_or_bottom = np.isclose(np.abs(points[:, 2]), 0.4, atol=1e-6).mean()
    assert top_or_bottom == pytest.approx(0.48 / 2.08, abs=0.02)
    np.testing.assert_array_equal(points, box_catalog.surface_points("table_000", n=5000, seed=3))
    assert not np.array_equal(points, box_catalog.surface_points("table_000", n=5000, seed=4))


def test_to_json(box_catalog, tmp_path):
    document = box_catalog.to_json()
    assert document["hash"] == "feedfacefeedface" and document["root"] == str(tmp_path)
    assert document["models"][1] == {"id": "table_001", "category": "table", "family": "box", "extents": [1.0, 1.0, 0.5],
                                     "symmetry": "c4", "split": "test", "mesh": str(tmp_path / "meshes" / "table_001.ply")}
    json.dumps(document)


def test_bad_index_is_rejected(tmp_path):
    (tmp_path / INDEX_FILE).write_text(json.dumps({"version": 99, "hash": "x", "categories": [], "models": []}))
    with pytest.raises(CatalogOutdated, match="index version .*recompose catalog build"):
        Catalog.load(tmp_path)
    assert issubclass(CatalogOutdated, ValueError)


def test_installed_hash_reads_the_index_or_says_none(tiny_catalog, tmp_path):
    assert installed_hash(tiny_catalog.root) == installed_hash(str(tiny_catalog.root)) == tiny_catalog.hash
    assert installed_hash(tmp_path / "nowhere") is None
    (tmp_path / INDEX_FILE).write_text(json.dumps({"version": 1, "hash": "0aebb50b06bbd91f", "models": []}))
    assert installed_hash(tmp_path) is None


def test_mesh_digest_rounds_to_the_grid_and_sees_a_millimetre():
    box = trimesh.creation.box(extents=(0.4, 0.6, 0.8))
    vertices = (np.asarray(box.vertices) + [0.1234567, -0.2345678, 0.3456789]).astype(np.float32).astype(np.float64)
    faces = np.asarray(box.faces)
    digest = mesh_digest(vertices, faces)
    assert len(digest) == 16 and digest == mesh_digest(vertices.copy(), faces.copy())
    # any change that keeps every coordinate in its grid cell: halfway to the cell centre, or
    # random noise up to 0.4 of the way to the cell's edge
    centres = np.rint(vertices / MESH_GRID_M) * MESH_GRID_M
    assert mesh_digest((vertices + centres) / 2, faces) == digest
    room = MESH_GRID_M / 2 - np.abs(vertices - centres)
    noise = np.random.default_rng(0).uniform(-0.4, 0.4, vertices.shape) * room
    assert np.abs(noise).max() > 0 and mesh_digest(vertices + noise, faces) == digest
    assert mesh_digest(vertices.astype(np.float32), faces.astype(np.int32)) == digest  # the same values, other dtypes
    moved = vertices.copy()
    moved[3, 2] += 1e-3
    assert mesh_digest(moved, faces) != digest
    nudged = vertices.copy()
    nudged[3, 2] += 2 * MESH_GRID_M
    assert mesh_digest(nudged, faces) != digest
    assert mesh_digest(vertices, faces[::-1]) != digest  # face order counts (surface samples follow it)
    assert mesh_digest(vertices, faces[:, [1, 2, 0]]) != digest
    with pytest.raises(ValueError, match=r"expected vertices \(V, 3\)"):
        mesh_digest(vertices[:, :2], faces)
    with pytest.raises(ValueError, match="finite"):
        mesh_digest(np.full((3, 3), np.nan), faces[:1])


def test_content_hash_covers_parameters_ids_splits_symmetries_and_digests():
    entries = [{"id": "table_000", "split": "train", "symmetry": "c2", "digest": "00112233445566aa", "family": "box"},
               {"id": "table_001", "split": "test", "symmetry": "c4", "digest": "8899aabbccddeeff", "family": "box"}]
    parameters = {"seed": 0, "variants_per_category": 2, "categories": ["table"]}
    base = content_hash(parameters, entries)
    assert len(base) == 16 and base == content_hash(dict(reversed(parameters.items())), [dict(e) for e in entries])
    assert base == content_hash(parameters, [{**entries[0], "family": "other"}, entries[1]])  # metadata, not identity
    assert base != content_hash({**parameters, "seed": 1}, entries)
    assert base != content_hash(parameters, entries[::-1])
    for field, value in (("id", "table_002"), ("split", "test"), ("symmetry", "none"), ("digest", "00112233445566ab")):
        assert base != content_hash(parameters, [{**entries[0], field: value}, entries[1]]), field


def test_verify_names_the_mesh_files_that_changed(tiny_catalog, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(tiny_catalog.root, root, ignore=shutil.ignore_patterns(".lock"))
    copy = Catalog.load(root)
    assert copy.hash == tiny_catalog.hash and copy.verify() == []
    mesh = copy.mesh("sofa_001")
    mesh.vertices[0] += [0.0, 0.0, 1e-3]
    mesh.export(copy.get("sofa_001").mesh_path, file_type="ply", encoding="binary")
    (root / "meshes" / "lamp_000.ply").unlink()
    assert Catalog.load(root).verify() == ["sofa_001", "lamp_000"]


def test_reads_the_built_tiny_catalog(tiny_catalog):
    again = Catalog.load(tiny_catalog.root)
    assert again.hash == tiny_catalog.hash and len(again.models) == 2 * len(CATEGORIES)
    model = again.of_category("chair", split="test")[0]
    assert again.surface_points(model.id, n=100).shape == (100, 3)


def test_common_catalog_stays_lean():
    code = ("import sys, common.catalog; "
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'sim', 'services', 'torch', 'open3d', 'trimesh'}); "
            "print(','.join(heavy))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert result.stdout.strip() == ""
