"""A folder of meshes as a CAD catalog (``recompose catalog import``; docs/scan2cad.md).

The paper retrieves ShapeNet models; a user who has ShapeNet, 3D-FUTURE or their own meshes turns
them into a catalog like the procedural one — the same ``index.json`` and canonical binary PLY
meshes, written by the same code (:mod:`sim.catalog.build`) — so retrieval, the metrics and
``recompose score`` use it unchanged.

The category map says which meshes and what they are: a CSV with a header, or JSON (a list of
such rows, or ``{"<model_id or file>": "<category>"}``). Columns: ``category`` (any name; see
:func:`common.catalog.untrained_category_warning` for names the networks do not know), and
``model_id`` or ``file`` or both; optionally ``symmetry`` (ours: none/c2/c4/inf, or Scan2CAD's
``__SYM_*``), ``split`` (train/test) and ``family``. A row's mesh is its ``file`` (relative to the
folder), else ``<model_id>.<ext>`` in the folder, else the only mesh file under a folder named
``<model_id>`` (ShapeNet's ``<synset>/<id>/models/model_normalized.obj``, 3D-FUTURE's ``<id>/...``);
its id is ``model_id``, else the file's stem.

Each mesh (obj, ply, glb, gltf, stl, off; read by trimesh, a scene's parts joined) is turned into
the canonical frame (``frame``: "canonical" for meshes already +z up with their front toward −y,
"shapenet" for ShapeNetCore v2's +y up, front −z, by :data:`common.scan2cad.SHAPENET_TO_OURS`),
scaled by ``unit_m`` (metres per mesh unit) and centred on its bounding box. Unlike the procedural
models an imported mesh need not be watertight: retrieval and the metrics only sample its
surface. The rows without a ``split`` are split per category as the procedural variants are
(:func:`sim.catalog.build.held_out_variants`, in map order); without ``symmetry``, "none".
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from common.catalog import SPLITS, SYMMETRIES, Catalog
from common.scan2cad import SHAPENET_TO_OURS, symmetry_from_name
from sim.catalog.build import (
    MESH_DIR,
    catalog_lock,
    catalog_progress,
    centred_mesh,
    held_out_variants,
    write_index,
    write_model,
)

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
"""Mesh files the importer reads."""

FRAMES: dict[str, np.ndarray] = {"canonical": np.eye(3), "shapenet": SHAPENET_TO_OURS}
"""Source frame -> the rotation (3, 3) taking its points to the canonical frame."""

MAP_COLUMNS = ("model_id", "file", "category", "symmetry", "split", "family")
"""Columns a category map may have."""

STAGING_DIR = ".import"
"""Folder under the catalog root the meshes of an import are written into before they replace its own."""

_MODEL_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass
class ImportConfig:
    """How meshes become catalog models."""

    frame: str = "canonical"
    """Axes of the source meshes: "canonical" (+z up, front −y) or "shapenet" (+y up, front −z)."""
    unit_m: float = 1.0
    """Metres per mesh unit (0.01 for centimetres)."""
    seed: int = 0
    """Seed of the train/test split of rows without a ``split``."""


@dataclass
class MapRow:
    """One model the category map names, its mesh found."""

    model_id: str
    mesh_path: Path
    category: str
    symmetry: str
    """Ours, one of common.catalog.SYMMETRIES."""
    split: str | None
    """"train", "test", or None: chosen by the seeded split."""
    family: str


def read_category_map(path: Path, source_dir: Path) -> list[MapRow]:
    """The rows of a category map (CSV or JSON, module docstring) with their meshes under ``source_dir``.

    ValueError, naming the map's row, for a missing column or mesh, a bad id, symmetry or split,
    or an id given twice.
    """
    path, source_dir = Path(path), Path(source_dir).resolve()
    if not source_dir.is_dir():
        raise ValueError(f"{source_dir}: not a folder")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"category map {path}: cannot read it ({exc})") from exc
    raw_rows = _json_rows(text, path) if path.suffix.lower() == ".json" else _csv_rows(text, path)
    if not raw_rows:
        raise ValueError(f"category map {path}: no rows")
    meshes = _MeshFinder(source_dir)
    rows, seen = [], set()
    for number, raw in enumerate(raw_rows, start=1):
        where = f"category map {path}, row {number}"
        unknown = sorted(set(raw) - set(MAP_COLUMNS))
        if unknown:
            raise ValueError(f"{where}: unknown columns {unknown}; expected some of {list(MAP_COLUMNS)}")
        if any(not isinstance(value, (str, int, float, type(None))) for value in raw.values()):
            raise ValueError(f"{where}: expected text or numbers, got {raw!r}"[:300])
        row = _map_row({key: str(value).strip() for key, value in raw.items() if value not in (None, "")},
                       meshes, where)
        if row.model_id in seen:
            raise ValueError(f"{where}: model id {row.model_id!r} appears twice")
        seen.add(row.model_id)
        rows.append(row)
    return rows


def canonical_import(path: Path, config: ImportConfig) -> trimesh.Trimesh:
    """The mesh file at ``path`` in the canonical frame: turned by ``config.frame``, scaled by
    ``config.unit_m``, centred on its bounding box (module docstring)."""
    if config.frame not in FRAMES:
        raise ValueError(f"frame: expected one of {list(FRAMES)}, got {config.frame!r}")
    if not (np.isfinite(config.unit_m) and config.unit_m > 0):
        raise ValueError(f"unit_m: expected a positive number, got {config.unit_m}")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh's loaders raise many types on a bad file; each is this one error
        raise ValueError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: holds no triangles")
    vertices = np.asarray(mesh.vertices, dtype=np.float64) @ FRAMES[config.frame].T * config.unit_m
    try:
        return centred_mesh(vertices, mesh.faces)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def import_catalog(source_dir: Path, category_map: Path, root: Path, config: ImportConfig | None = None,
                   progress: bool = True) -> Catalog:
    """Write the meshes ``category_map`` names under ``source_dir`` as a catalog at ``root`` and load it.

    ValueError for a bad map (before anything is written) or a bad mesh. Meshes are written one at
    a time into a staging folder under ``root``, which replaces the catalog there only once every
    mesh has been read, so a failed import leaves what was at ``root`` as it was.
    """
    config = config or ImportConfig()
    root, source_dir = Path(root), Path(source_dir).resolve()
    rows = read_category_map(category_map, source_dir)
    unsplit: dict[str, list[int]] = defaultdict(list)
    for index, row in enumerate(rows):
        if row.split is None:
            unsplit[row.category].append(index)
    splits = [row.split for row in rows]
    for category, indices in unsplit.items():
        held_out = held_out_variants(config.seed, category, len(indices))
        for rank, index in enumerate(indices):
            splits[index] = "test" if rank in held_out else "train"
    categories = list(dict.fromkeys(row.category for row in rows))
    parameters = {"origin": "imported", "frame": config.frame, "unit_m": float(config.unit_m), "seed": int(config.seed),
                  "categories": categories}
    staging = root / STAGING_DIR
    with catalog_lock(root):
        shutil.rmtree(staging, ignore_errors=True)
        (staging / MESH_DIR).mkdir(parents=True)
        try:
            entries = []
            with catalog_progress(progress) as bar:
                task = bar.add_task("", total=len(rows))
                for row, split in zip(rows, splits, strict=True):
                    bar.update(task, description=row.model_id)
                    mesh = canonical_import(row.mesh_path, config)
                    entries.append(write_model(staging, row.model_id, row.category, row.family, row.symmetry, split,
                                               mesh, {"source": str(row.mesh_path.relative_to(source_dir))}))
                    bar.advance(task)
            shutil.rmtree(root / MESH_DIR, ignore_errors=True)
            os.replace(staging / MESH_DIR, root / MESH_DIR)
            write_index(root, parameters, categories, entries, origin="imported")
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    return Catalog.load(root)


def _map_row(raw: dict[str, str], meshes: _MeshFinder, where: str) -> MapRow:
    category = raw.get("category")
    if not category:
        raise ValueError(f"{where}: no category")
    if "model_id" not in raw and "file" not in raw:
        raise ValueError(f"{where}: give a model_id or a file")
    try:
        mesh_path = meshes.named(raw["file"]) if "file" in raw else meshes.of_model(raw["model_id"])
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from exc
    model_id = raw.get("model_id", mesh_path.stem)
    if not _MODEL_ID.match(model_id):
        raise ValueError(f"{where}: model id {model_id!r} must be letters, digits, '_', '.' or '-' "
                         "(it names the model's mesh file)")
    symmetry = raw.get("symmetry", "none")
    if symmetry not in SYMMETRIES:
        try:
            symmetry = symmetry_from_name(symmetry)
        except ValueError as exc:
            raise ValueError(f"{where}: symmetry: expected one of {SYMMETRIES} or a Scan2CAD sym, got "
                             f"{symmetry!r}") from exc
    split = raw.get("split")
    if split is not None and split not in SPLITS:
        raise ValueError(f"{where}: split: expected one of {SPLITS}, got {split!r}")
    return MapRow(model_id=model_id, mesh_path=mesh_path, category=category, symmetry=symmetry, split=split,
                  family=raw.get("family", "imported"))


class _MeshFinder:
    """Finds a map row's mesh file under the source folder (module docstring); the folder is walked
    once, on the first row that needs a search, so a ShapeNet-sized tree costs one walk, not one a row."""

    def __init__(self, source_dir: Path):
        self.source_dir = source_dir
        self._by_folder: dict[str, list[Path]] | None = None

    def named(self, relative: str) -> Path:
        """The mesh file at ``relative`` under the source folder."""
        path = (self.source_dir / relative).resolve()
        if not path.is_relative_to(self.source_dir) or not path.is_file():
            raise ValueError(f"no mesh file {relative!r} in {self.source_dir}")
        if path.suffix.lower() not in MESH_SUFFIXES:
            raise ValueError(f"{relative!r} is not a mesh file ({', '.join(MESH_SUFFIXES)})")
        return path

    def of_model(self, model_id: str) -> Path:
        """``<model_id>.<ext>`` in the source folder, else the only mesh file under a folder named ``model_id``."""
        found = [self.source_dir / f"{model_id}{suffix}" for suffix in MESH_SUFFIXES
                 if (self.source_dir / f"{model_id}{suffix}").is_file()]
        if not found:
            found = self._folders().get(model_id, [])
        if len(found) != 1:
            what = "no mesh file" if not found else f"{len(found)} mesh files ({', '.join(p.name for p in found[:3])})"
            raise ValueError(f"{what} for model {model_id!r} in {self.source_dir}; name it in a 'file' column")
        return found[0]

    def _folders(self) -> dict[str, list[Path]]:
        """Folder name -> the mesh files anywhere under a folder of that name."""
        if self._by_folder is None:
            self._by_folder = defaultdict(list)
            for path in sorted(self.source_dir.rglob("*")):
                if path.is_file() and path.suffix.lower() in MESH_SUFFIXES:
                    for folder in path.relative_to(self.source_dir).parents:
                        if folder.name:
                            self._by_folder[folder.name].append(path)
        return self._by_folder


def _json_rows(text: str, path: Path) -> list[dict[str, Any]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"category map {path}: not JSON ({exc})") from exc
    if isinstance(data, dict):
        return [{"file" if key.lower().endswith(MESH_SUFFIXES) else "model_id": key, "category": value}
                for key, value in data.items()]
    if isinstance(data, list) and all(isinstance(row, dict) for row in data):
        return data
    raise ValueError(f"category map {path}: expected {{model_id or file: category}} or a list of rows")


def _csv_rows(text: str, path: Path) -> list[dict[str, Any]]:
    reader = csv.DictReader(io.StringIO(text))
    if not reader.fieldnames or "category" not in reader.fieldnames:
        raise ValueError(f"category map {path}: expected a CSV header with 'category' and 'model_id' or 'file', "
                         f"got {reader.fieldnames}")
    rows = list(reader)
    for number, row in enumerate(rows, start=1):
        if None in row:
            raise ValueError(f"category map {path}, row {number}: more fields than the header names")
    return rows
