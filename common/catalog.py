"""Read-only access to the procedural CAD catalog (DESIGN §2, §6 "Data"; paper §6.1).

The paper retrieves ShapeNet models aligned by Scan2CAD; we retrieve from a procedural catalog
that ``sim.catalog`` builds once into a cache directory (``recompose catalog build``). This module
is how everything else reads it: the simulator (meshes), retrieval (category lists, surface
samples), metrics (symmetries, surface samples) and the segmentation error model (confusable
categories). It imports neither ``sim`` nor torch nor open3d, so services stay lean.

On disk: ``<root>/index.json`` holds the catalog hash (generator version + build parameters), the
build parameters and one entry per model; ``<root>/meshes/<id>.ply`` holds each model as one
watertight mesh in the canonical frame (DESIGN §3: centred at its bounding-box centre, +z up,
front toward -y, metres).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from common.paths import catalog_dir

if TYPE_CHECKING:
    import trimesh

CATEGORIES: tuple[str, ...] = (
    "chair", "table", "desk", "sofa", "bed", "cabinet", "bookshelf", "nightstand", "display", "lamp",
    "trash_bin", "toilet", "bathtub", "plant",
)
"""Every category the catalog can hold, in a fixed order."""

_CONFUSABLE_GROUPS: tuple[tuple[str, ...], ...] = (
    ("chair", "sofa"), ("table", "desk"), ("cabinet", "nightstand", "bookshelf"), ("display", "lamp"),
)

CONFUSABLE: dict[str, tuple[str, ...]] = {
    category: tuple(other for group in _CONFUSABLE_GROUPS if category in group for other in group if other != category)
    for category in CATEGORIES
}
"""Categories a segmenter may mistake each category for (symmetric; empty where none)."""

SYMMETRIES: tuple[str, ...] = ("none", "c2", "c4", "inf")
"""Rotational symmetries about z: none, 2-fold, 4-fold, continuous."""

_SYMMETRY_ORDER = {"none": 1, "c2": 2, "c4": 4}

SPLITS: tuple[str, ...] = ("train", "test")
"""Catalog splits: networks train on scans of train variants, evaluation rooms use test variants."""

INDEX_FILE = "index.json"
"""Name of the catalog index inside its root."""

INDEX_VERSION = 1
"""Layout version of index.json."""


class CatalogNotFound(FileNotFoundError):
    """No catalog index under the given root."""


def symmetry_yaws(symmetry: str, n_continuous: int = 36) -> np.ndarray:
    """Yaw angles (rad, (K,)) about z that map a model of ``symmetry`` onto itself, 0 first.

    "none" gives [0], "c2" [0, pi], "c4" the four quarter turns, and "inf" ``n_continuous``
    evenly spaced samples of the full turn.
    """
    if symmetry == "inf":
        if n_continuous < 1:
            raise ValueError(f"n_continuous: expected >= 1, got {n_continuous}")
        order = n_continuous
    elif symmetry in _SYMMETRY_ORDER:
        order = _SYMMETRY_ORDER[symmetry]
    else:
        raise ValueError(f"symmetry: expected one of {SYMMETRIES}, got {symmetry!r}")
    return np.arange(order) * (2 * np.pi / order)


def default_catalog_dir() -> Path:
    """``$RECOMPOSE_CATALOG`` if set, else ``$RECOMPOSE_CACHE/catalog``, else ``~/.cache/recompose/catalog``."""
    return catalog_dir()


@dataclass(frozen=True)
class ModelInfo:
    """Metadata of one catalog model."""

    id: str
    """Unique model id, "<category>_<variant:03d>"."""
    category: str
    family: str
    """Parametric family the model was built from (e.g. "swivel_office", "pedestal_round")."""
    extents: tuple[float, float, float]
    """Bounding-box size in the canonical frame (m): x width, y depth, z height."""
    symmetry: str
    """Rotational symmetry about z, one of SYMMETRIES."""
    split: str
    """"train" or "test"."""
    mesh_path: Path
    """The model's mesh file (binary PLY, canonical frame)."""

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "category": self.category, "family": self.family, "extents": list(self.extents),
                "symmetry": self.symmetry, "split": self.split, "mesh": str(self.mesh_path)}


def _model_from_entry(root: Path, entry: dict[str, Any]) -> ModelInfo:
    extents = tuple(float(v) for v in entry["extents"])
    if len(extents) != 3 or min(extents) <= 0:
        raise ValueError(f"catalog model {entry.get('id')!r}: bad extents {entry['extents']!r}")
    if entry["symmetry"] not in SYMMETRIES or entry["split"] not in SPLITS:
        raise ValueError(f"catalog model {entry['id']!r}: bad symmetry or split")
    return ModelInfo(id=str(entry["id"]), category=str(entry["category"]), family=str(entry["family"]),
                     extents=extents, symmetry=entry["symmetry"], split=entry["split"],
                     mesh_path=root / entry["mesh"])


class Catalog:
    """The models of a built catalog, with cached meshes and surface samples."""

    def __init__(self, root: Path, hash: str, models: list[ModelInfo], categories: list[str]):
        self.root = root
        self.hash = hash
        self.models = models
        self.categories = categories
        self._by_id = {model.id: model for model in models}
        if len(self._by_id) != len(models):
            raise ValueError("catalog: duplicate model ids")
        self._meshes: dict[str, trimesh.Trimesh] = {}
        self._samples: dict[tuple[str, int, int], np.ndarray] = {}

    @classmethod
    def load(cls, root: Path | None = None) -> Catalog:
        """Read ``root/index.json`` (root defaults to default_catalog_dir()); CatalogNotFound if absent."""
        root = Path(root) if root is not None else default_catalog_dir()
        index_path = root / INDEX_FILE
        if not index_path.is_file():
            raise CatalogNotFound(f"no CAD catalog at {root} (missing {INDEX_FILE}); run `recompose catalog build`")
        index = json.loads(index_path.read_text())
        if index.get("version") != INDEX_VERSION:
            raise ValueError(f"{index_path}: expected index version {INDEX_VERSION}, got {index.get('version')!r}")
        models = [_model_from_entry(root, entry) for entry in index["models"]]
        return cls(root, str(index["hash"]), models, list(index["categories"]))

    def get(self, model_id: str) -> ModelInfo:
        """The model with id ``model_id`` (KeyError if unknown)."""
        if model_id not in self._by_id:
            raise KeyError(f"no catalog model {model_id!r}")
        return self._by_id[model_id]

    def of_category(self, category: str, split: str | None = None) -> list[ModelInfo]:
        """Models of ``category``, optionally only those of ``split``, in catalog order."""
        if split is not None and split not in SPLITS:
            raise ValueError(f"split: expected one of {SPLITS} or None, got {split!r}")
        return [m for m in self.models if m.category == category and (split is None or m.split == split)]

    def mesh(self, model_id: str) -> trimesh.Trimesh:
        """The model's mesh in the canonical frame; a copy of the cached one, free to modify."""
        if model_id not in self._meshes:
            import trimesh

            loaded = trimesh.load(self.get(model_id).mesh_path, process=False, force="mesh")
            self._meshes[model_id] = loaded
        return self._meshes[model_id].copy()

    def surface_points(self, model_id: str, n: int = 10000, seed: int = 0) -> np.ndarray:
        """``n`` points (n, 3) sampled uniformly by area on the model's surface, canonical frame.

        Deterministic for a given (model, n, seed) and cached; the array is read-only.
        """
        if n < 1:
            raise ValueError(f"n: expected >= 1, got {n}")
        key = (model_id, n, seed)
        if key not in self._samples:
            import trimesh

            mesh = self.mesh(model_id)
            points, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
            points = np.asarray(points, dtype=np.float64)
            points.flags.writeable = False
            self._samples[key] = points
        return self._samples[key]

    def to_json(self) -> dict[str, Any]:
        """What ``recompose catalog list --json`` prints."""
        return {"models": [model.to_json() for model in self.models], "categories": list(self.categories),
                "hash": self.hash, "root": str(self.root)}
