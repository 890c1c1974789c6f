"""The scene files ``recompose score`` and ``recompose export`` read, told apart by their content.

Three formats hold placed objects (docs/conventions.md, docs/scan2cad.md): our ``recomposition.json``
(``{"layout", "objects"}``), our SceneSpec (``{"version", "floor", "objects", ...}``) and a Scan2CAD
annotation (``[{"id_scan", "trs", "aligned_models"}, ...]``). Any of them may be either side of a
score: each is read into objects of recomposition.json form in our world frame, and both sides go
through the same scorer, so a figure never depends on which format a side came in.

- The default protocol (docs/metrics.md) takes models' extents, symmetries and surfaces from the
  catalog, so every model either side names must be in it. A recomposition.json scored against a
  SceneSpec is passed to the scorer exactly as the scan runner passes it, so the figures are the
  scan's ``report.json`` figures.
- The Scan2CAD protocol (:mod:`sim.scan2cad_metrics`) needs only extents and symmetries: a Scan2CAD
  side brings its own (``bbox``, ``sym``), our formats take them from the catalog.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from common.catalog import Catalog
from common.geometry import quat_to_matrix
from common.scan2cad import export_scan, is_annotation, parse_annotations, scan_objects, select_scan
from common.scene_spec import SceneSpec

if TYPE_CHECKING:
    from sim.metrics import SceneMetrics
    from sim.model_geometry import ModelGeometry
    from sim.scan2cad_metrics import AlignedObject, AlignmentAccuracy

FORMATS = ("recomposition", "scene_spec", "scan2cad")
"""What :func:`detect_format` tells apart."""


@dataclass
class SceneFile:
    """The placed objects of one file, in recomposition.json form, our world frame."""

    path: Path
    format: str
    """One of FORMATS."""
    objects: list[dict[str, Any]]
    """Objects with ``id``, ``category``, ``cad_id`` (or, in a SceneSpec, ``mesh``), ``translation``,
    ``rotation``, ``scale``; a Scan2CAD file's also carry ``extents`` and ``symmetry``."""
    spec: SceneSpec | None = None
    """The SceneSpec itself, when the file is one."""


def detect_format(data: Any) -> str:
    """Which of FORMATS parsed JSON is, by its keys; ValueError naming the three when it is none."""
    if is_annotation(data):
        return "scan2cad"
    if isinstance(data, dict) and isinstance(data.get("objects"), list):
        return "scene_spec" if "floor" in data and "version" in data else "recomposition"
    raise ValueError("expected a recomposition.json ({\"objects\": [...]}), a SceneSpec ({\"version\", \"floor\", "
                     "\"objects\"}) or a Scan2CAD annotation ([{\"id_scan\", \"trs\", \"aligned_models\"}, ...])")


def load_scene_file(path: Path, scan: str | None = None) -> SceneFile:
    """Read and validate ``path`` in whichever format it is; ``scan`` picks a Scan2CAD file's scan
    (needed when it holds several). ValueError, prefixed with the file name, when it cannot be read."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable JSON file ({exc})") from exc
    try:
        kind = detect_format(data)
        if kind == "scan2cad":
            return SceneFile(path, kind, scan_objects(select_scan(parse_annotations(data), scan)))
        if kind == "scene_spec":
            spec = SceneSpec.from_dict(data, base_dir=path.parent)
            return SceneFile(path, kind, spec.to_dict()["objects"], spec)
        return SceneFile(path, kind, data["objects"])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def check_in_catalog(scene: SceneFile, catalog: Catalog) -> None:
    """ValueError naming the first object whose ``cad_id`` the catalog does not hold."""
    for index, obj in enumerate(scene.objects):
        cad_id = obj.get("cad_id") if isinstance(obj, dict) else None
        if isinstance(cad_id, str):
            try:
                _require_model(catalog, cad_id)
            except ValueError as exc:
                raise ValueError(f"{scene.path}: objects[{index}]: {exc}") from exc


def _require_model(catalog: Catalog, cad_id: str) -> None:
    try:
        catalog.get(cad_id)
    except KeyError as exc:
        raise ValueError(f"model {cad_id!r} is not in the catalog at {catalog.root} (import its meshes with "
                         "`recompose catalog import`)") from exc


def default_metrics(prediction: SceneFile, truth: SceneFile, geometry: ModelGeometry) -> SceneMetrics:
    """The default protocol's figures of ``prediction`` against ``truth``, ``geometry`` over the
    catalog every model is in."""
    from sim.metrics import parse_predictions, recomposition_metrics

    for scene in (prediction, truth):
        check_in_catalog(scene, geometry.catalog)
    gt = truth.spec if truth.spec is not None else parse_predictions({"objects": truth.objects})
    return recomposition_metrics(gt, {"objects": prediction.objects}, geometry)


def aligned_objects(scene: SceneFile, geometry: Callable[[], ModelGeometry]) -> list[AlignedObject]:
    """A file's objects as :class:`sim.scan2cad_metrics.AlignedObject`: extents and symmetry from the
    file where it gives them (Scan2CAD), else from ``geometry()``, which returns a ModelGeometry (called
    only for our formats, so scoring two Scan2CAD files needs no catalog)."""
    from sim.scan2cad_metrics import AlignedObject

    aligned = []
    for index, obj in enumerate(scene.objects):
        where = f"{scene.path}: objects[{index}]"
        if not isinstance(obj, dict):
            raise ValueError(f"{where}: expected an object, got {obj!r}")
        try:
            scale = np.asarray(obj.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64)
            if scale.shape != (3,):
                raise ValueError(f"scale: expected 3 numbers, got {obj.get('scale')!r}")
            rotation = quat_to_matrix(np.asarray(obj.get("rotation", [1.0, 0.0, 0.0, 0.0]), dtype=np.float64))
            if scene.format == "scan2cad":
                extents, symmetry = np.asarray(obj["extents"], dtype=np.float64), obj["symmetry"]
            else:
                cad_id, mesh = obj.get("cad_id"), obj.get("mesh")
                named = [name for name in (cad_id, mesh) if name is not None]
                if len(named) != 1 or not isinstance(named[0], str) or not named[0]:
                    raise ValueError(f"expected exactly one of cad_id and mesh, a name, got cad_id={cad_id!r}, "
                                     f"mesh={mesh!r}")
                source = geometry()
                if cad_id is not None:
                    _require_model(source.catalog, cad_id)
                extents, symmetry = source.extents(cad_id, mesh), source.symmetry(cad_id, mesh)
            aligned.append(AlignedObject(id=str(obj.get("id", index)), category=str(obj.get("category", "")),
                                         translation=obj.get("translation"), rotation=rotation,
                                         extents=extents * scale, symmetry=symmetry))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from exc
    return aligned


def scan2cad_metrics(prediction: SceneFile, truth: SceneFile,
                     geometry: Callable[[], ModelGeometry]) -> AlignmentAccuracy:
    """The Scan2CAD protocol's figures of ``prediction`` (in its order) against ``truth``."""
    from sim.scan2cad_metrics import alignment_accuracy

    return alignment_accuracy(aligned_objects(truth, geometry), aligned_objects(prediction, geometry))


def scan2cad_export(scene: SceneFile, catalog: Catalog, id_scan: str) -> list[dict[str, Any]]:
    """A ``full_annotations.json`` of one scan holding ``scene``'s objects, with each model's
    extents and symmetry from ``catalog`` (its index only: no mesh is read)."""

    def model_info(cad_id: str) -> tuple[np.ndarray, str]:
        model = catalog.get(cad_id)
        return np.asarray(model.extents, dtype=np.float64), model.symmetry

    try:
        return [export_scan(id_scan, scene.objects, model_info).to_json()]
    except ValueError as exc:
        raise ValueError(f"{scene.path}: {exc}") from exc
