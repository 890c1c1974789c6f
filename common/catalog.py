"""Read-only access to the procedural CAD catalog (paper §6.1; docs/architecture.md).

The paper retrieves ShapeNet models aligned by Scan2CAD; we retrieve from a procedural catalog
that ``sim.catalog`` builds once into a cache directory (``recompose catalog build``), or from one
imported from a user's meshes (``recompose catalog import``, docs/scan2cad.md). This module
is how everything else reads it: the simulator (meshes), retrieval (category lists, surface
samples), metrics (symmetries, surface samples) and the segmentation error model (confusable
categories). It imports neither ``sim`` nor torch nor open3d, so services stay lean.

On disk: ``<root>/index.json`` holds the catalog hash, the build key, the build parameters, the
origin ("procedural" or "imported") and one entry per model; ``<root>/meshes/<id>.ply`` holds each
model as one mesh (watertight when procedural) in the canonical frame (centred at its bounding-box
centre, +z up, front toward -y, metres).

The catalog hash is the catalog's identity: a hash of the build parameters and, per model in
catalog order, its id, split, symmetry and mesh digest (:func:`mesh_digest`: vertices rounded to
MESH_GRID_M, faces in their stored order). Weights record it and the services compare it, so a
catalog whose meshes differ (say, built by another manifold3d) has another hash even when its
parameters are the same. The build key (generator version, parameters, mesh-library versions)
only decides whether a cached catalog must be rebuilt (``sim.catalog.ensure_catalog``).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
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
"""The procedural catalog's categories, in a fixed order, and the only ones the shipped networks were
trained on: the segmenter's classes (services/segmentation/net.py), the RGCN's category one-hot
(services/perception/rgcn/scene_graph.py) and the shapes the retrieval networks learned. An imported
catalog (``recompose catalog import``) may hold others: :func:`untrained_categories`."""

SYMMETRIES: tuple[str, ...] = ("none", "c2", "c4", "inf")
"""Rotational symmetries about z: none, 2-fold, 4-fold, continuous."""

_SYMMETRY_ORDER = {"none": 1, "c2": 2, "c4": 4}

SPLITS: tuple[str, ...] = ("train", "test")
"""Catalog splits: networks train on scans of train variants, evaluation rooms use test variants."""

INDEX_FILE = "index.json"
"""Name of the catalog index inside its root."""

INDEX_VERSION = 2
"""Layout version of index.json (2: the hash covers the meshes; entries carry mesh digests)."""

MESH_GRID_M = 1e-5
"""Grid the mesh digest rounds vertex coordinates to, metres. Far finer than anything downstream
sees (1 cm fusion voxels, 1 mm depth noise), far coarser than the float32 the PLY files keep
(~1e-7 m at 1 m): a moved vertex changes the digest, a last-bit difference only where a
coordinate lies within that bit of a cell boundary."""

HASH_DIGITS = 16
"""Hex digits kept of the SHA-256 of the catalog hash and the mesh digests."""


class CatalogNotFound(FileNotFoundError):
    """No catalog index under the given root."""


class CatalogOutdated(ValueError):
    """A catalog index of another layout version: the catalog must be rebuilt."""


def mesh_digest(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Digest (HASH_DIGITS hex) of one mesh: its vertex and face counts, vertices (V, 3) in metres
    rounded to MESH_GRID_M as little-endian int64, and faces (F, 3) as little-endian int64.

    Order counts: faces are hashed as stored, since the seeded surface samples that retrieval
    embeds are drawn face by face.
    """
    vertices, faces = np.asarray(vertices), np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"expected vertices (V, 3) and faces (F, 3), got {vertices.shape} and {faces.shape}")
    if not np.isfinite(vertices).all():
        raise ValueError("vertices: expected finite coordinates")
    digest = hashlib.sha256(np.array([len(vertices), len(faces)], dtype="<i8").tobytes())
    digest.update(np.rint(vertices / MESH_GRID_M).astype("<i8").tobytes())
    digest.update(faces.astype("<i8").tobytes())
    return digest.hexdigest()[:HASH_DIGITS]


def content_hash(parameters: dict[str, Any], entries: Sequence[dict[str, Any]]) -> str:
    """The catalog hash (HASH_DIGITS hex) of the build parameters and the index entries, in order:
    each entry's id, split, symmetry and mesh ``digest``.

    It needs only the index, so it costs microseconds; checking the digests against the mesh
    files is :meth:`Catalog.verify`.
    """
    models = [[entry["id"], entry["split"], entry["symmetry"], entry["digest"]] for entry in entries]
    payload = json.dumps({"parameters": parameters, "models": models}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:HASH_DIGITS]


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


def untrained_categories(categories: Sequence[str]) -> list[str]:
    """The ``categories`` outside CATEGORIES, in their order: names the shipped networks never saw."""
    return [category for category in categories if category not in CATEGORIES]


def untrained_category_warning(categories: Sequence[str]) -> str:
    """What a catalog holding ``categories`` can expect of the shipped networks, or "" when they
    know every one (docs/scan2cad.md, "Categories the networks know").

    The segmenter votes only for CATEGORIES and the RGCN sees any other category as unknown, so the
    category prior cannot score the others: retrieval still finds their models by shape, by shape
    alone when the votes name no category the catalog holds, but ranks them down (classical: does
    not search them) when the votes name one it does.
    """
    unknown = untrained_categories(categories)
    if not unknown:
        return ""
    return (f"catalog categories {', '.join(unknown)} are not among the {len(CATEGORIES)} the shipped networks were "
            f"trained on ({', '.join(CATEGORIES)}): the segmenter never votes for them, so the category prior cannot "
            "score them; retrieval finds their models by shape alone when the votes name no category of this "
            "catalog, and ranks them below the voted categories' models otherwise")


def default_catalog_dir() -> Path:
    """``$RECOMPOSE_CATALOG`` if set, else ``$RECOMPOSE_CACHE/catalog``, else ``~/.cache/recompose/catalog``."""
    return catalog_dir()


def installed_hash(root: Path | str | None = None) -> str | None:
    """The hash of the catalog at ``root`` (default_catalog_dir() if None or ""), read from its
    index alone; None when there is none this code reads (missing, or of another index version).
    How a service that never touches meshes learns which catalog is installed."""
    try:
        return Catalog.load(Path(root).expanduser() if root else None).hash
    except (CatalogNotFound, CatalogOutdated):
        return None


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
    digest: str = ""
    """:func:`mesh_digest` of the mesh as built ("" in a hand-written index: then it is not checked)."""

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
                     mesh_path=root / entry["mesh"], digest=str(entry.get("digest", "")))


class Catalog:
    """The models of a built catalog, with cached meshes and surface samples."""

    def __init__(self, root: Path, hash: str, models: list[ModelInfo], categories: list[str], build_key: str = "",
                 mesh_libraries: dict[str, str] | None = None, origin: str = "procedural"):
        self.root = root
        self.hash = hash
        """The catalog hash (module docstring): what weights and requests name."""
        self.models = models
        self.categories = categories
        self.build_key = build_key
        """What the cache compares to decide a rebuild ("" in a hand-written index)."""
        self.mesh_libraries = mesh_libraries or {}
        """Versions of the mesh libraries that built it (empty in a hand-written index)."""
        self.origin = origin
        """"procedural" (``recompose catalog build``) or "imported" (``recompose catalog import``)."""
        self._by_id = {model.id: model for model in models}
        if len(self._by_id) != len(models):
            raise ValueError("catalog: duplicate model ids")
        self._meshes: dict[str, trimesh.Trimesh] = {}
        self._samples: dict[tuple[str, int, int], np.ndarray] = {}

    @classmethod
    def load(cls, root: Path | None = None) -> Catalog:
        """Read ``root/index.json`` (root defaults to default_catalog_dir()), not the meshes.

        Raises CatalogNotFound if it is absent, CatalogOutdated if it has another layout version.
        """
        root = Path(root) if root is not None else default_catalog_dir()
        index_path = root / INDEX_FILE
        if not index_path.is_file():
            raise CatalogNotFound(f"no CAD catalog at {root} (missing {INDEX_FILE}); run `recompose catalog build`")
        index = json.loads(index_path.read_text())
        if index.get("version") != INDEX_VERSION:
            raise CatalogOutdated(f"{index_path}: expected index version {INDEX_VERSION}, got {index.get('version')!r}; "
                                  "rebuild it with `recompose catalog build`")
        models = [_model_from_entry(root, entry) for entry in index["models"]]
        return cls(root, str(index["hash"]), models, list(index["categories"]), str(index.get("build_key", "")),
                   dict(index.get("mesh_libraries", {})), str(index.get("origin", "procedural")))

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

    def verify(self) -> list[str]:
        """Ids of the models whose mesh file no longer has the digest the index records (missing
        files included; models without a recorded digest are not checked). Reads every mesh: about
        0.4 s for the default catalog, so it is what ``recompose catalog build`` runs, not every load."""
        import trimesh

        changed = []
        for model in self.models:
            if not model.digest:
                continue
            if not model.mesh_path.is_file():
                changed.append(model.id)
                continue
            mesh = trimesh.load(model.mesh_path, process=False, force="mesh")
            if mesh_digest(mesh.vertices, mesh.faces) != model.digest:
                changed.append(model.id)
        return changed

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
                "hash": self.hash, "mesh_libraries": dict(self.mesh_libraries), "root": str(self.root)}
