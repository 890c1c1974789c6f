"""Tests of sim/catalog: every model one watertight body in the canonical frame at a real size,
the train/test split, determinism, the symmetry claims, the catalog hash (it covers the meshes),
the cache (ensure_catalog and its build key), the CLI, and that the default catalog the lock
builds is the one the shipped weights were trained on."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import sim.catalog.build as catalog_build
from common.catalog import CATEGORIES, INDEX_FILE, MESH_GRID_M, Catalog, content_hash, symmetry_yaws
from common.geometry import yaw_matrix
from services.app.cli.catalog import catalog_app
from sim.catalog import build_catalog, build_key, catalog_parameters, ensure_catalog, open_catalog
from sim.catalog.build import held_out_variants
from sim.catalog.families import FAMILIES

SIZE_RANGES_M = {
    "chair": ((0.35, 0.95), (0.35, 0.95), (0.7, 1.3)),
    "table": ((0.4, 2.3), (0.4, 1.2), (0.34, 0.8)),
    "desk": ((0.85, 1.9), (0.5, 1.5), (0.71, 0.77)),
    "sofa": ((1.4, 2.9), (0.8, 1.9), (0.7, 0.95)),
    "bed": ((0.95, 2.1), (2.0, 2.4), (0.8, 2.2)),
    "cabinet": ((0.38, 1.95), (0.4, 0.75), (0.42, 2.15)),
    "bookshelf": ((0.5, 1.9), (0.25, 0.5), (0.3, 2.15)),
    "nightstand": ((0.38, 0.65), (0.34, 0.5), (0.44, 0.67)),
    "display": ((0.45, 1.5), (0.1, 0.35), (0.3, 0.95)),
    "lamp": ((0.15, 1.9), (0.15, 0.7), (0.25, 2.15)),
    "trash_bin": ((0.2, 0.45), (0.2, 0.45), (0.25, 0.9)),
    "toilet": ((0.34, 0.7), (0.55, 0.95), (0.65, 2.2)),
    "bathtub": ((0.95, 2.3), (0.7, 1.7), (0.5, 0.8)),
    "plant": ((0.15, 1.2), (0.15, 1.2), (0.3, 2.2)),
}
"""Plausible (width, depth, height) ranges per category (m), from furniture standards."""

MAX_FACES = 4000
"""Meshes must stay small so rendering stays fast."""


def check_model_geometry(catalog: Catalog) -> None:
    """Every model: one closed body, centred, its stored extents those of its mesh, a real size."""
    for model in catalog.models:
        mesh = catalog.mesh(model.id)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, model.id
        assert len(mesh.split(only_watertight=False)) == 1, model.id
        assert len(mesh.faces) <= MAX_FACES, (model.id, len(mesh.faces))
        lo, hi = mesh.bounds
        size = float(np.max(hi - lo))
        assert np.all(np.abs((lo + hi) / 2) <= 1e-6 * size), (model.id, (lo + hi) / 2)
        np.testing.assert_allclose(hi - lo, model.extents, atol=1e-9, err_msg=model.id)
        assert np.all(np.abs(mesh.vertices) <= np.asarray(model.extents) / 2 + 1e-9), model.id
        for axis, (low, high) in enumerate(SIZE_RANGES_M[model.category]):
            assert low <= model.extents[axis] <= high, (model.id, model.family, model.extents)


def rotated_distance(catalog: Catalog, model_id: str, yaw: float, scene) -> float:
    """Largest distance (m) from the model's surface samples, turned by ``yaw``, to its own surface."""
    import open3d as o3d

    points = catalog.surface_points(model_id, n=2000) @ yaw_matrix(yaw).T
    distances = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    return float(distances.max())


def check_symmetry_claims(catalog: Catalog) -> None:
    """Each declared symmetry yaw maps the mesh onto itself (to within its tessellation), and the
    next finer turn (pi for none, pi/2 for c2, pi/4 for c4) moves part of it by over a centimetre."""
    import open3d as o3d

    finer_turn = {"none": np.pi, "c2": np.pi / 2, "c4": np.pi / 4}
    for model in catalog.models:
        mesh = catalog.mesh(model.id)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
        tolerance = 0.003 + 0.002 * max(model.extents)
        yaws = symmetry_yaws(model.symmetry, n_continuous=6)
        if model.symmetry == "inf":
            yaws = np.append(yaws, 1.0)
        for yaw in yaws:
            assert rotated_distance(catalog, model.id, yaw, scene) < tolerance, (model.id, model.family, yaw)
        if model.symmetry in finer_turn:
            assert rotated_distance(catalog, model.id, finer_turn[model.symmetry], scene) > 0.01, (model.id, model.family)


def test_tiny_catalog_models_are_single_watertight_canonical_bodies(tiny_catalog):
    check_model_geometry(tiny_catalog)


def test_tiny_catalog_symmetry_claims_hold(tiny_catalog):
    check_symmetry_claims(tiny_catalog)


def test_tiny_catalog_counts_and_split(tiny_catalog):
    assert tiny_catalog.categories == list(CATEGORIES)
    assert Counter((m.category, m.split) for m in tiny_catalog.models) == {
        (category, split): 1 for category in CATEGORIES for split in ("train", "test")}
    assert [m.id for m in tiny_catalog.of_category("lamp")] == ["lamp_000", "lamp_001"]
    for category in CATEGORIES:
        assert [m.family for m in tiny_catalog.of_category(category)] == [f.name for f in FAMILIES[category][:2]]


def test_every_category_has_at_least_five_families():
    assert set(FAMILIES) == set(CATEGORIES)
    for category, families in FAMILIES.items():
        assert len(families) >= 5, category
        assert len({f.name for f in families}) == len(families), category


def test_held_out_variants_are_a_fifth_or_more_and_seeded():
    for count in range(2, 31):
        held_out = held_out_variants(0, "chair", count)
        assert 0.2 * count <= len(held_out) <= count - 1
        assert held_out <= set(range(count))
    assert len(held_out_variants(0, "chair", 12)) == 3
    assert held_out_variants(5, "sofa", 12) == held_out_variants(5, "sofa", 12)
    assert any(held_out_variants(seed, "sofa", 12) != held_out_variants(0, "sofa", 12) for seed in range(1, 6))


def test_same_seed_gives_same_catalog(tiny_catalog, tmp_path):
    again = build_catalog(tmp_path / "again", variants_per_category=2, progress=False)
    assert again.hash == tiny_catalog.hash
    assert [m.id for m in again.models] == [m.id for m in tiny_catalog.models]
    for model in again.models:
        first, second = tiny_catalog.mesh(model.id), again.mesh(model.id)
        np.testing.assert_array_equal(first.vertices, second.vertices)
        np.testing.assert_array_equal(first.faces, second.faces)
        assert tiny_catalog.get(model.id).split == model.split
    other = build_catalog(tmp_path / "other", seed=1, variants_per_category=2, categories=["chair"], progress=False)
    assert other.hash != tiny_catalog.hash
    assert not np.array_equal(other.mesh("chair_000").vertices, tiny_catalog.mesh("chair_000").vertices)


def test_build_key_covers_the_parameters_and_the_mesh_libraries(monkeypatch):
    base = build_key(catalog_parameters())
    assert base == build_key(catalog_parameters(0, 12, list(reversed(CATEGORIES))))
    assert base != build_key(catalog_parameters(seed=1))
    assert base != build_key(catalog_parameters(variants_per_category=13))
    assert base != build_key(catalog_parameters(categories=["chair"]))
    installed = catalog_build.mesh_library_versions()
    assert set(installed) == {"manifold3d", "trimesh"}
    monkeypatch.setattr(catalog_build, "mesh_library_versions", lambda: {**installed, "manifold3d": "4.0.0"})
    assert build_key(catalog_parameters()) != base


def test_the_hash_is_the_content_of_the_index_and_the_files(tiny_catalog):
    index = json.loads((tiny_catalog.root / INDEX_FILE).read_text())
    assert tiny_catalog.hash == index["hash"] == content_hash(index["parameters"], index["models"])
    assert tiny_catalog.build_key == build_key(index["parameters"]) != tiny_catalog.hash
    assert tiny_catalog.mesh_libraries == catalog_build.mesh_library_versions()
    assert tiny_catalog.verify() == []  # the PLY files give back the digests of the meshes as built
    assert len({model.digest for model in tiny_catalog.models}) == len(tiny_catalog.models)


def _moving_one_vertex(model_id: str, offset_m: float):
    """A build_model that moves vertex 0 of ``model_id`` by ``offset_m`` along z."""
    build_model = catalog_build.build_model

    def build(category: str, variant: int, seed: int):
        mesh, family, symmetry, params = build_model(category, variant, seed)
        if f"{category}_{variant:03d}" == model_id:
            mesh.vertices[0, 2] += offset_m
        return mesh, family, symmetry, params

    return build


def test_the_hash_changes_when_one_mesh_moves_a_millimetre(tiny_catalog, tmp_path, monkeypatch):
    monkeypatch.setattr(catalog_build, "build_model", _moving_one_vertex("bed_001", 1e-3))
    moved = build_catalog(tmp_path / "moved", variants_per_category=2, progress=False)
    assert moved.build_key == tiny_catalog.build_key and moved.hash != tiny_catalog.hash
    assert [m.id for m in moved.models if m.digest != tiny_catalog.get(m.id).digest] == ["bed_001"]


def test_the_hash_ignores_changes_below_the_rounding_grid(tiny_catalog, tmp_path, monkeypatch):
    build_model = catalog_build.build_model

    def snapped_halfway(category: str, variant: int, seed: int):
        """Every vertex moved halfway to the centre of its MESH_GRID_M cell (float32 kept)."""
        mesh, family, symmetry, params = build_model(category, variant, seed)
        centres = np.rint(mesh.vertices / MESH_GRID_M) * MESH_GRID_M
        mesh.vertices = ((mesh.vertices + centres) / 2).astype(np.float32).astype(np.float64)
        return mesh, family, symmetry, params

    monkeypatch.setattr(catalog_build, "build_model", snapped_halfway)
    snapped = build_catalog(tmp_path / "snapped", variants_per_category=2, progress=False)
    changed = sum(not np.array_equal(snapped.mesh(m.id).vertices, tiny_catalog.mesh(m.id).vertices)
                  for m in snapped.models)
    assert changed >= 20  # the files do differ (but for models whose vertices already sit on the grid)...
    assert snapped.hash == tiny_catalog.hash  # ...but not at the 10 µm the hash looks at


def test_bad_parameters_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="variants_per_category"):
        build_catalog(tmp_path, variants_per_category=1, progress=False)
    with pytest.raises(ValueError, match="categories"):
        build_catalog(tmp_path, categories=["chair", "spaceship"], progress=False)


def test_ensure_catalog_reuses_and_rebuilds(tmp_path):
    root = tmp_path / "cache"
    first = ensure_catalog(root, variants_per_category=2, categories=["table", "lamp"], progress=False)
    index_mtime = (root / INDEX_FILE).stat().st_mtime_ns
    same = ensure_catalog(root, variants_per_category=2, categories=["lamp", "table"], progress=False)
    assert same.hash == first.hash and (root / INDEX_FILE).stat().st_mtime_ns == index_mtime
    bigger = ensure_catalog(root, variants_per_category=3, categories=["table"], progress=False)
    assert bigger.hash != first.hash
    assert sorted(m.id for m in bigger.models) == ["table_000", "table_001", "table_002"]
    assert sorted(p.name for p in (root / "meshes").glob("*.ply")) == ["table_000.ply", "table_001.ply", "table_002.ply"]
    (root / "meshes" / "table_001.ply").unlink()
    repaired = ensure_catalog(root, variants_per_category=3, categories=["table"], progress=False)
    assert repaired.get("table_001").mesh_path.is_file()


def test_other_mesh_libraries_rebuild_the_cache_and_keep_the_hash_of_the_same_meshes(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    first = ensure_catalog(root, variants_per_category=2, categories=["lamp"], progress=False)
    index_mtime = (root / INDEX_FILE).stat().st_mtime_ns
    installed = catalog_build.mesh_library_versions()
    monkeypatch.setattr(catalog_build, "mesh_library_versions", lambda: {**installed, "trimesh": "5.2.5"})
    rebuilt = ensure_catalog(root, variants_per_category=2, categories=["lamp"], progress=False)
    assert (root / INDEX_FILE).stat().st_mtime_ns != index_mtime
    assert rebuilt.build_key != first.build_key and rebuilt.mesh_libraries["trimesh"] == "5.2.5"
    assert rebuilt.hash == first.hash  # these "other" libraries built the same meshes


def test_an_index_of_the_previous_version_is_rebuilt(tmp_path):
    root = tmp_path / "old"
    current = ensure_catalog(root, variants_per_category=2, categories=["table"], progress=False)
    index = json.loads((root / INDEX_FILE).read_text())
    old = {"version": 1, "generator_version": index["generator_version"], "hash": "0aebb50b06bbd91f",
           "parameters": index["parameters"], "categories": index["categories"],
           "models": [{k: v for k, v in entry.items() if k != "digest"} for entry in index["models"]]}
    (root / INDEX_FILE).write_text(json.dumps(old))
    assert ensure_catalog(root, variants_per_category=2, categories=["table"], progress=False).hash == current.hash
    (root / INDEX_FILE).write_text(json.dumps(old))
    reopened = open_catalog(root)  # rebuilt with the parameters the old index records
    assert reopened.hash == current.hash and [m.id for m in reopened.models] == ["table_000", "table_001"]


def test_cli_build_and_list_json(tmp_path):
    root = tmp_path / "cli"
    result = CliRunner().invoke(catalog_app, ["build", "--root", str(root), "--variants", "2"])
    assert result.exit_code == 0, result.output
    built = Catalog.load(root)
    assert f"catalog {built.hash} (content hash)" in result.output and "manifold3d" in result.output
    listing = subprocess.run([sys.executable, "-m", "services.app.cli", "catalog", "list", "--root", str(root), "--json"],
                             capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[2])
    document = json.loads(listing.stdout)
    assert set(document) == {"models", "categories", "hash", "mesh_libraries", "root"}
    assert document["mesh_libraries"] == catalog_build.mesh_library_versions()
    assert document["categories"] == list(CATEGORIES) and len(document["models"]) == 2 * len(CATEGORIES)
    model = document["models"][0]
    assert set(model) == {"id", "category", "family", "extents", "symmetry", "split", "mesh"}
    assert Path(model["mesh"]).is_file() and len(model["extents"]) == 3
    assert document["hash"] == built.hash
    mesh_path = built.get("chair_000").mesh_path
    mesh_path.write_bytes(Catalog.load(root).mesh("table_000").export(file_type="ply", encoding="binary"))
    repaired = CliRunner().invoke(catalog_app, ["build", "--root", str(root), "--variants", "2"])
    assert repaired.exit_code == 0, repaired.output
    assert "1 mesh files differ from their digests (chair_000); rebuilding" in repaired.output
    assert Catalog.load(root).verify() == [] and Catalog.load(root).hash == built.hash


@pytest.fixture(scope="module")
def full_catalog(tmp_path_factory) -> Catalog:
    """The default catalog (12 variants of every category), as the installed libraries build it."""
    return build_catalog(tmp_path_factory.mktemp("full"), progress=False)


def test_the_shipped_weights_were_trained_on_the_default_catalog_the_lock_builds(full_catalog):
    pytest.importorskip("torch")
    from services.perception.pose.infer import PLAIN_CHAMFER_WEIGHTS, SHIPPED_POSE_WEIGHTS, read_weights
    from services.perception.rgcn.infer import SHIPPED_RGCN_WEIGHTS, load_rgcn
    from services.retrieval.weights import SHIPPED_WEIGHTS, load_weights

    trained_on = {path.name: read_weights(path)["catalog_hash"] for path in (SHIPPED_POSE_WEIGHTS, PLAIN_CHAMFER_WEIGHTS)}
    trained_on["rgcn.pt"] = load_rgcn(SHIPPED_RGCN_WEIGHTS)[1]["catalog_hash"]
    trained_on["retrieval.pt"] = load_weights(SHIPPED_WEIGHTS)[1]["catalog_hash"]
    assert trained_on == dict.fromkeys(trained_on, full_catalog.hash), full_catalog.mesh_libraries


def test_full_default_catalog(full_catalog):
    catalog = full_catalog
    assert len(catalog.models) == 12 * len(CATEGORIES)
    for category in CATEGORIES:
        models = catalog.of_category(category)
        assert len(models) == 12
        assert len(catalog.of_category(category, "test")) == 3
        assert len({m.family for m in models}) == min(12, len(FAMILIES[category]))
    check_model_geometry(catalog)
    check_symmetry_claims(catalog)
