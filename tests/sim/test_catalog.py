"""Tests of sim/catalog: every model one watertight body in the canonical frame at a real size,
the train/test split, determinism, the symmetry claims, the cache (ensure_catalog) and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from common.catalog import CATEGORIES, INDEX_FILE, Catalog, symmetry_yaws
from common.geometry import yaw_matrix
from services.app.cli.catalog import catalog_app
from sim.catalog import build_catalog, catalog_hash, catalog_parameters, ensure_catalog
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


def test_hash_covers_the_parameters():
    base = catalog_hash(catalog_parameters())
    assert base == catalog_hash(catalog_parameters(0, 12, list(reversed(CATEGORIES))))
    assert base != catalog_hash(catalog_parameters(seed=1))
    assert base != catalog_hash(catalog_parameters(variants_per_category=13))
    assert base != catalog_hash(catalog_parameters(categories=["chair"]))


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


def test_cli_build_and_list_json(tmp_path):
    root = tmp_path / "cli"
    result = CliRunner().invoke(catalog_app, ["build", "--root", str(root), "--variants", "2"])
    assert result.exit_code == 0, result.output
    listing = subprocess.run([sys.executable, "-m", "services.app.cli", "catalog", "list", "--root", str(root), "--json"],
                             capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[2])
    document = json.loads(listing.stdout)
    assert set(document) == {"models", "categories", "hash", "root"}
    assert document["categories"] == list(CATEGORIES) and len(document["models"]) == 2 * len(CATEGORIES)
    model = document["models"][0]
    assert set(model) == {"id", "category", "family", "extents", "symmetry", "split", "mesh"}
    assert Path(model["mesh"]).is_file() and len(model["extents"]) == 3
    assert document["hash"] == Catalog.load(root).hash


def test_full_default_catalog(tmp_path):
    catalog = build_catalog(tmp_path / "full", progress=False)
    assert len(catalog.models) == 12 * len(CATEGORIES)
    for category in CATEGORIES:
        models = catalog.of_category(category)
        assert len(models) == 12
        assert len(catalog.of_category(category, "test")) == 3
        assert len({m.family for m in models}) == min(12, len(FAMILIES[category]))
    check_model_geometry(catalog)
    check_symmetry_claims(catalog)
