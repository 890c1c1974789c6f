"""Building the procedural CAD catalog into its cache directory (paper §6.1).

Each model is one family design, made a single watertight body (union of its parts, internal
pockets filled), moved into the canonical frame (bounding-box centre at the origin, +z up, front
toward -y) and written as binary PLY; ``index.json`` records the catalog hash, the build key,
the build parameters and every model's metadata with its mesh digest. Each category's variants
are split into train and test (at least TEST_FRACTION test, chosen by a seeded permutation) so
that evaluation rooms can use shapes the networks never saw, as the paper's Scan2CAD split does
with scenes.

Two hashes, for two questions. The catalog hash (``common.catalog.content_hash``) says *what the
catalog is*: it covers every mesh, so weights trained on it can tell another catalog apart, even
one built from the same parameters by another manifold3d or trimesh. The build key says *whether
a cached catalog is what this code would build now*: the generator version, the parameters and
the versions of the mesh libraries, compared from the index alone, so that deciding costs a file
read rather than a rebuild (seconds) or re-reading every mesh (:meth:`Catalog.verify`).
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.metadata
import json
import math
import os
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import manifold3d as m3d
import numpy as np
import trimesh
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from common.catalog import (
    CATEGORIES,
    INDEX_FILE,
    INDEX_VERSION,
    Catalog,
    CatalogNotFound,
    CatalogOutdated,
    content_hash,
    default_catalog_dir,
    mesh_digest,
)
from sim.catalog.families import family_of
from sim.catalog.shapes import ParamSampler, single_body

GENERATOR_VERSION = "2"
"""Bumped whenever a family, the split or the file layout changes, so cached catalogs rebuild."""

TEST_FRACTION = 0.25
"""Share of each category's variants held out as the test split (at least one variant)."""

MESH_DIR = "meshes"
"""Folder of the model meshes inside the catalog root."""

MESH_LIBRARIES = ("manifold3d", "trimesh")
"""The packages whose versions shape the meshes (booleans, tessellation, PLY export)."""

_SPLIT_STREAM = 1_000_003
"""Generator stream that draws the split, apart from the models' parameter streams."""


def _category_key(category: str) -> int:
    return zlib.crc32(category.encode())


def catalog_parameters(seed: int = 0, variants_per_category: int = 12,
                       categories: Sequence[str] | None = None) -> dict[str, Any]:
    """The build parameters, validated and normalised (categories in CATEGORIES order)."""
    if variants_per_category < 2:
        raise ValueError(f"variants_per_category: expected >= 2 (a train and a test variant), got {variants_per_category}")
    chosen = list(CATEGORIES) if categories is None else list(categories)
    unknown = sorted(set(chosen) - set(CATEGORIES))
    if unknown or not chosen:
        raise ValueError(f"categories: expected a non-empty subset of {CATEGORIES}, got {chosen}")
    return {"seed": int(seed), "variants_per_category": int(variants_per_category),
            "categories": [c for c in CATEGORIES if c in chosen]}


def mesh_library_versions() -> dict[str, str]:
    """The installed version of each of MESH_LIBRARIES."""
    return {name: importlib.metadata.version(name) for name in MESH_LIBRARIES}


def build_key(parameters: dict[str, Any]) -> str:
    """Cache key (16 hex digits) of building the normalised ``parameters`` here: the generator
    version, the parameters and the mesh libraries' versions. Not the catalog's identity (that is
    its content hash): only what decides whether a cached catalog is rebuilt."""
    payload = json.dumps({"generator_version": GENERATOR_VERSION, "mesh_libraries": mesh_library_versions(),
                          **parameters}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def held_out_variants(seed: int, category: str, count: int) -> set[int]:
    """Indices of the variants of ``category`` held out for test: ceil(TEST_FRACTION * count), >= 1."""
    n_test = max(1, math.ceil(TEST_FRACTION * count))
    order = np.random.default_rng([seed, _category_key(category), _SPLIT_STREAM]).permutation(count)
    return {int(v) for v in order[:n_test]}


def centred_mesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """The mesh of ``vertices`` (V, 3), metres, and ``faces`` (F, 3) moved so its bounding-box centre
    is the origin (the canonical frame's origin), every extent checked positive.

    Vertices are rounded to float32, the precision the PLY file keeps, so the extents recorded
    in the index are exactly those of the stored mesh.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"expected vertices (V, 3) and faces (F >= 1, 3), got {vertices.shape} and {faces.shape}")
    if not np.isfinite(vertices).all():
        raise ValueError("mesh has non-finite vertex coordinates")
    vertices = vertices - (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    vertices = vertices.astype(np.float32).astype(np.float64)
    result = trimesh.Trimesh(vertices, faces, process=False)
    if np.any(result.extents <= 0):
        raise ValueError(f"mesh is flat: extents {result.extents.tolist()}")
    return result


def canonical_mesh(solid: m3d.Manifold) -> trimesh.Trimesh:
    """A manifold3d solid as a :func:`centred_mesh`; checks it is closed."""
    mesh = solid.to_mesh64()
    result = centred_mesh(np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3], mesh.tri_verts)
    if not (result.is_watertight and result.is_winding_consistent and result.volume > 0):
        raise ValueError("mesh is not a closed, consistently wound solid")
    return result


def build_model(category: str, variant: int, seed: int) -> tuple[trimesh.Trimesh, str, str, dict[str, Any]]:
    """Variant ``variant`` of ``category``: (canonical mesh, family name, symmetry, parameters)."""
    family = family_of(category, variant)
    sampler = ParamSampler(np.random.default_rng([seed, _category_key(category), variant]))
    design = family.make(sampler)
    try:
        mesh = canonical_mesh(single_body(design.solid))
    except ValueError as error:
        raise ValueError(f"{category} variant {variant} ({family.name}, {sampler.values}): {error}") from error
    return mesh, family.name, design.symmetry, sampler.values


@contextmanager
def catalog_lock(root: Path) -> Iterator[None]:
    """Hold an exclusive lock on the catalog root, so concurrent builders take turns."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def catalog_progress(progress: bool) -> Progress:
    """The progress bar of writing a catalog, on stderr (``progress`` False: silent)."""
    columns = (TextColumn("catalog {task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    return Progress(*columns, console=Console(stderr=True), disable=not progress, transient=True)


def write_model(root: Path, model_id: str, category: str, family: str, symmetry: str, split: str,
                mesh: trimesh.Trimesh, params: dict[str, Any]) -> dict[str, Any]:
    """Write a canonical ``mesh`` as ``root/meshes/<model_id>.ply`` (binary) and return its index entry."""
    relative = f"{MESH_DIR}/{model_id}.ply"
    (root / relative).write_bytes(mesh.export(file_type="ply", encoding="binary"))
    return {"id": model_id, "category": category, "family": family, "extents": [float(v) for v in mesh.extents],
            "symmetry": symmetry, "split": split, "mesh": relative, "faces": len(mesh.faces),
            "digest": mesh_digest(mesh.vertices, mesh.faces), "params": params}


def write_index(root: Path, parameters: dict[str, Any], categories: list[str], entries: list[dict[str, Any]],
                origin: str = "procedural") -> None:
    """Remove the mesh files no entry names, then write ``index.json`` atomically: the catalog hash,
    the build key of ``parameters``, the mesh libraries, ``origin`` ("procedural", or "imported"
    for ``recompose catalog import``, which :func:`ensure_catalog` never rebuilds) and the entries."""
    kept = {Path(entry["mesh"]).name for entry in entries}
    for stale in (root / MESH_DIR).glob("*.ply"):
        if stale.name not in kept:
            stale.unlink()
    index = {"version": INDEX_VERSION, "generator_version": GENERATOR_VERSION, "hash": content_hash(parameters, entries),
             "build_key": build_key(parameters), "mesh_libraries": mesh_library_versions(), "origin": origin,
             "parameters": parameters, "categories": categories, "models": entries}
    partial = root / f"{INDEX_FILE}.partial"
    partial.write_text(json.dumps(index, indent=1))
    os.replace(partial, root / INDEX_FILE)


def _write_catalog(root: Path, parameters: dict[str, Any], progress: bool) -> None:
    (root / MESH_DIR).mkdir(parents=True, exist_ok=True)
    count = parameters["variants_per_category"]
    jobs = [(category, variant) for category in parameters["categories"] for variant in range(count)]
    entries = []
    with catalog_progress(progress) as bar:
        task = bar.add_task("", total=len(jobs))
        for category, variant in jobs:
            model_id = f"{category}_{variant:03d}"
            bar.update(task, description=model_id)
            mesh, family, symmetry, params = build_model(category, variant, parameters["seed"])
            split = "test" if variant in held_out_variants(parameters["seed"], category, count) else "train"
            entries.append(write_model(root, model_id, category, family, symmetry, split, mesh, params))
            bar.advance(task)
    write_index(root, parameters, parameters["categories"], entries)


def build_catalog(root: Path, *, seed: int = 0, variants_per_category: int = 12,
                  categories: Sequence[str] | None = None, progress: bool = True) -> Catalog:
    """Build (or rebuild) the catalog into ``root`` and load it."""
    root = Path(root)
    parameters = catalog_parameters(seed, variants_per_category, categories)
    with catalog_lock(root):
        _write_catalog(root, parameters, progress)
    return Catalog.load(root)


def _current(root: Path, expected_key: str) -> Catalog | None:
    """The catalog at ``root`` if it exists in this index version, was built under ``expected_key``
    and has all its mesh files (a file read and a stat per model; the meshes are not re-read); an
    imported catalog whatever its key and files, since its meshes come from a user's files, which
    no build can remake."""
    try:
        catalog = Catalog.load(root)
    except (CatalogNotFound, CatalogOutdated):
        return None
    if catalog.origin == "imported":
        return catalog
    if catalog.build_key != expected_key or not all(model.mesh_path.is_file() for model in catalog.models):
        return None
    return catalog


def ensure_catalog(root: Path | None = None, **build_kwargs: Any) -> Catalog:
    """The catalog at ``root`` (default_catalog_dir() if None), built first if missing or stale.

    ``build_kwargs`` are build_catalog's keywords; the stored build key must be the key of these
    parameters under the installed mesh libraries, otherwise the catalog is rebuilt (and gets a
    new catalog hash if its meshes came out different). An imported catalog is returned as it is.
    """
    root = Path(root) if root is not None else default_catalog_dir()
    progress = build_kwargs.pop("progress", True)
    parameters = catalog_parameters(**build_kwargs)
    expected = build_key(parameters)
    catalog = _current(root, expected)
    if catalog is not None:
        return catalog
    with catalog_lock(root):
        catalog = _current(root, expected)
        if catalog is None:
            _write_catalog(root, parameters, progress)
            catalog = Catalog.load(root)
    return catalog


def open_catalog(root: Path | None = None) -> Catalog:
    """The catalog a user points at, as built; the default catalog when none is given.

    A catalog already at ``root`` is used whatever parameters built it (a small test catalog
    stays small), and one of an older index version is rebuilt with the parameters it records;
    an empty ``root``, or no root at all (the default cache dir), gets the default catalog built
    by :func:`ensure_catalog`.
    """
    if root is not None:
        try:
            return Catalog.load(root)
        except CatalogNotFound:
            pass
        except CatalogOutdated:
            recorded = json.loads((Path(root) / INDEX_FILE).read_text()).get("parameters", {})
            return ensure_catalog(root, **recorded)
    return ensure_catalog(root)

