"""Geometry of the models a SceneSpec or a recomposition names: extents, symmetry, surface samples.

The metrics (docs/metrics.md: SE on OBB extents, RE up to the model's symmetry, GE as a chamfer
distance on 10k surface samples) and the room generator both need, for a placed object, its
canonical extents, mesh and surface points, whether the object names a catalog model
(``cad_id``) or a mesh file a user wrote into a SceneSpec (``mesh``). :class:`ModelGeometry`
answers all of them from one cache, so that scoring every iteration of a scan samples each model
once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import trimesh


class ModelSource(Protocol):
    """What this module needs from the CAD catalog (:class:`common.catalog.Catalog`)."""

    def get(self, model_id: str) -> Any:
        """Metadata with ``extents`` (3,) and ``symmetry`` ("none" | "c2" | "c4" | "inf")."""

    def mesh(self, model_id: str) -> trimesh.Trimesh:
        """The model's mesh in its canonical frame."""

    def surface_points(self, model_id: str, n: int = 10000, seed: int = 0) -> np.ndarray:
        """(n, 3) points sampled on the model's surface, canonical frame."""


@dataclass
class ModelGeometryConfig:
    """How surface samples are drawn."""

    n_surface_samples: int = 10000
    """Points sampled per model surface (docs/metrics.md: 10k)."""
    sample_seed: int = 0
    """Seed of the surface sampling, so scores repeat exactly."""


def model_key(cad_id: str | None, mesh: str | None) -> tuple[str, str]:
    """("cad", id) or ("mesh", path) for an object that names exactly one of the two."""
    if (cad_id is None) == (mesh is None):
        raise ValueError(f"expected exactly one of cad_id and mesh, got cad_id={cad_id!r}, mesh={mesh!r}")
    return ("cad", cad_id) if cad_id is not None else ("mesh", str(mesh))


class ModelGeometry:
    """Cached extents, symmetry, meshes and surface samples of catalog models and mesh files."""

    def __init__(self, catalog: ModelSource | None, config: ModelGeometryConfig | None = None):
        self.catalog = catalog
        self.config = config or ModelGeometryConfig()
        self._meshes: dict[tuple[str, str], trimesh.Trimesh] = {}
        self._samples: dict[tuple[str, str], np.ndarray] = {}

    def _catalog(self, cad_id: str) -> ModelSource:
        if self.catalog is None:
            raise ValueError(f"model {cad_id!r} names the catalog, but no catalog was given")
        return self.catalog

    def mesh(self, cad_id: str | None = None, mesh: str | None = None) -> trimesh.Trimesh:
        """The model's mesh in its canonical frame (a mesh file is loaded once)."""
        key = model_key(cad_id, mesh)
        if key not in self._meshes:
            if key[0] == "cad":
                self._meshes[key] = self._catalog(key[1]).mesh(key[1])
            else:
                try:
                    self._meshes[key] = trimesh.load(key[1], force="mesh")
                except (OSError, ValueError) as exc:
                    raise ValueError(f"cannot load mesh {key[1]}: {exc}") from exc
        return self._meshes[key]

    def extents(self, cad_id: str | None = None, mesh: str | None = None) -> np.ndarray:
        """Canonical extents (3,) (width x, depth y, height z), metres."""
        kind, name = model_key(cad_id, mesh)
        if kind == "cad":
            return np.asarray(self._catalog(name).get(name).extents, dtype=np.float64)
        return np.asarray(self.mesh(mesh=name).extents, dtype=np.float64)

    def symmetry(self, cad_id: str | None = None, mesh: str | None = None) -> str:
        """Rotational symmetry about z; a mesh file carries no metadata, so "none"."""
        kind, name = model_key(cad_id, mesh)
        return str(self._catalog(name).get(name).symmetry) if kind == "cad" else "none"

    def surface_points(self, cad_id: str | None = None, mesh: str | None = None) -> np.ndarray:
        """(n_surface_samples, 3) surface samples in the canonical frame, read-only, cached."""
        key = model_key(cad_id, mesh)
        if key not in self._samples:
            n, seed = self.config.n_surface_samples, self.config.sample_seed
            if key[0] == "cad":
                points = self._catalog(key[1]).surface_points(key[1], n=n, seed=seed)
            else:
                points, _ = trimesh.sample.sample_surface(self.mesh(mesh=key[1]), n, seed=seed)
            points = np.array(points, dtype=np.float64)
            if points.shape != (n, 3):
                raise ValueError(f"surface samples of {key[1]}: expected ({n}, 3), got {points.shape}")
            points.setflags(write=False)
            self._samples[key] = points
        return self._samples[key]


def place_points(points: np.ndarray, rotation: np.ndarray, scale: np.ndarray,
                 translation: np.ndarray) -> np.ndarray:
    """Canonical points (N, 3) of a placed model in the world: R · (scale ⊙ x) + t.

    ``rotation`` (3, 3), ``scale`` (3,), ``translation`` (3,) metres (docs/conventions.md).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {points.shape}")
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3):
        raise ValueError(f"rotation: expected (3, 3), got {rotation.shape}")
    return (points * np.asarray(scale, dtype=np.float64)) @ rotation.T + np.asarray(translation, dtype=np.float64)
