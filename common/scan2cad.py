"""Scan2CAD's annotation format, ``full_annotations.json``, read and written in our frames (docs/scan2cad.md).

Scan2CAD (Avetisyan et al., CVPR 2019; github.com/skanti/Scan2CAD) aligns ShapeNetCore v2 models
to ScanNet scans; the paper we follow evaluates on it (§6.1). Its annotation file is a list of
scans, ``[{"id_scan", "trs": {"translation", "rotation" (w, x, y, z), "scale"}, "aligned_models":
[{"catid_cad", "id_cad", "trs", "bbox", "center", "sym"}, ...]}, ...]``. This module parses and
validates it (every malformed entry is a ``ValueError`` naming its place), and converts each aligned
model to and from our placed-object form (docs/conventions.md), so any of our files can be scored
against Scan2CAD data and back.

Frames, as Scan2CAD's own code uses them (``Routines/Script/SE3.py``, ``EvaluateBenchmark.py``):

- an aligned model's ``trs`` maps a point p of the CAD model's frame into the annotation's world as
  R·(s ⊙ (p − center)) + t, so ``translation`` is the world position of the model's bounding-box
  centre (``center``, in the CAD frame; ``bbox`` holds the half extents there) — our canonical
  origin. The scan's ``trs`` maps the scan into that world; the benchmark scores in the scan's
  frame, inv(M_scan)·M_cad, and so does this module: **our world is the scan frame** (z up, metres,
  as a ScanNet scan is).
- ShapeNetCore v2 models are +y up with their front toward −z (the chairs of the repository's
  ``Assets/shapenet-sample``: backrests at +z); ours are +z up, front toward −y. A canonical
  point x_ours = A·x_shapenet with A below (a half turn about (0, 1, 1)/√2, A = Aᵀ = A⁻¹): x →
  −x, y → z, z → y. Scales and extents permute with it: (x, y, z)_ours = (x, z, y)_shapenet.
- Export writes each scan's ``trs`` as W, a −90° turn about x (z up → y up, the rotation Scan2CAD's
  files carry for ScanNet scans), with no translation and unit scale, so the models stand in a
  y-up world as in Scan2CAD's data.

So an object placed at (t, R, s) in our world and an aligned model (t_w, R_w, s_w) of a scan
(t_s, R_s, σ) are related by t = R_sᵀ(t_w − t_s)/σ, R = R_sᵀ·R_w·A, s = P·s_w/σ (P swaps y and z);
on export t_w = W·t, R_w = W·R·A, s_w = P·s. A yaw θ about our z becomes a turn of θ + 180°
about Scan2CAD's y.

Categories map to ShapeNet synset ids (:data:`CATEGORY_SYNSETS`) and back; a category without a
ShapeNet synset is written ``recompose:<category>`` and a synset we do not name is read as
``shapenet:<synset>``, so the mapping is one-to-one both ways. ``id_cad`` is our catalog model
id, unchanged (an imported ShapeNet catalog keeps ShapeNet's ids). Symmetries map one-to-one
(:data:`SYMMETRY_NAMES`). Keypoints are neither written nor read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.catalog import SYMMETRIES
from common.geometry import TURN_Z_UP_TO_Y_UP, matrix_to_quat, quat_to_matrix

SHAPENET_TO_OURS = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
"""A: canonical point of a ShapeNetCore v2 model (+y up, front −z) -> ours (+z up, front −y)."""

OURS_TO_SCAN2CAD_WORLD = TURN_Z_UP_TO_Y_UP
"""W: our world (z up) -> the y-up world export writes, (x, y, z) -> (x, z, −y): the scan trs."""

AXES_SHAPENET_TO_OURS = (0, 2, 1)
"""Ours axis i is ShapeNet's axis AXES_SHAPENET_TO_OURS[i] (scales, extents, bbox)."""

CATEGORY_SYNSETS: dict[str, str] = {
    "chair": "03001627",
    "table": "04379243",
    "desk": "03179701",
    "sofa": "04256520",
    "bed": "02818832",
    "cabinet": "02933112",
    "bookshelf": "02871439",
    "display": "03211117",
    "lamp": "03636649",
    "trash_bin": "02747177",
    "bathtub": "02808440",
    "plant": "03991062",
}
"""Our category -> the ShapeNet (WordNet 3.0) synset id. The eight of the Scan2CAD benchmark's
classes are as its ``EvaluateBenchmark.py`` names them; desk is ShapeNetCore's sub-synset of table
(Scan2CAD files desks under table, 04379243); plant is ShapeNetCore's ``pot`` (flowerpot), whose
models are potted plants. ShapeNet has no toilet and no nightstand: they get placeholder ids."""

PLACEHOLDER_PREFIX = "recompose:"
"""``catid_cad`` of a category without a ShapeNet synset: this prefix + the category name."""

SHAPENET_PREFIX = "shapenet:"
"""Category name of a synset :data:`CATEGORY_SYNSETS` does not name: this prefix + the synset id."""

SYMMETRY_NAMES: dict[str, str] = {"none": "__SYM_NONE", "c2": "__SYM_ROTATE_UP_2", "c4": "__SYM_ROTATE_UP_4",
                                  "inf": "__SYM_ROTATE_UP_INF"}
"""Our symmetry (rotations about the model's up axis) -> Scan2CAD's ``sym``."""

_SYNSET_CATEGORIES = {synset: category for category, synset in CATEGORY_SYNSETS.items()}
_SYMMETRIES_BY_NAME = {name: symmetry for symmetry, name in SYMMETRY_NAMES.items()}
if tuple(SYMMETRY_NAMES) != SYMMETRIES:
    raise RuntimeError(f"Scan2CAD symmetry names {tuple(SYMMETRY_NAMES)} do not match {SYMMETRIES}")


def category_to_catid(category: str) -> str:
    """The ``catid_cad`` of one of our categories (module docstring: synset, or placeholder)."""
    if not isinstance(category, str) or not category:
        raise ValueError(f"category: expected a non-empty name, got {category!r}")
    if category in CATEGORY_SYNSETS:
        return CATEGORY_SYNSETS[category]
    if category.startswith(SHAPENET_PREFIX) and len(category) > len(SHAPENET_PREFIX):
        return category[len(SHAPENET_PREFIX):]
    return PLACEHOLDER_PREFIX + category


def catid_to_category(catid: str) -> str:
    """Our category of a ``catid_cad``: the inverse of :func:`category_to_catid`."""
    if not isinstance(catid, str) or not catid:
        raise ValueError(f"catid_cad: expected a non-empty string, got {catid!r}")
    if catid in _SYNSET_CATEGORIES:
        return _SYNSET_CATEGORIES[catid]
    if catid.startswith(PLACEHOLDER_PREFIX) and len(catid) > len(PLACEHOLDER_PREFIX):
        return catid[len(PLACEHOLDER_PREFIX):]
    return SHAPENET_PREFIX + catid


def symmetry_from_name(name: str) -> str:
    """Our symmetry ("none", "c2", "c4", "inf") of a Scan2CAD ``sym``; ValueError for another name."""
    if name not in _SYMMETRIES_BY_NAME:
        raise ValueError(f"expected one of {', '.join(_SYMMETRIES_BY_NAME)}, got {name!r}")
    return _SYMMETRIES_BY_NAME[name]


@dataclass
class Trs:
    """A Scan2CAD transform: x -> R(rotation)·(scale ⊙ x) + translation."""

    translation: np.ndarray
    """(3,) metres."""
    rotation: np.ndarray
    """(4,) unit quaternion (w, x, y, z)."""
    scale: np.ndarray
    """(3,) positive factors along the transformed frame's axes."""

    def to_json(self) -> dict[str, list[float]]:
        return {"translation": [float(v) for v in self.translation], "rotation": [float(v) for v in self.rotation],
                "scale": [float(v) for v in self.scale]}


@dataclass
class AlignedModel:
    """One CAD model aligned to a scan, in Scan2CAD's frames (module docstring)."""

    catid_cad: str
    id_cad: str
    trs: Trs
    """CAD frame -> the annotation's world."""
    bbox: np.ndarray
    """(3,) half extents of the model in its own frame (ShapeNet axes), metres before scaling."""
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) the model's bounding-box centre in its own frame."""
    sym: str = "__SYM_NONE"

    def to_json(self) -> dict[str, Any]:
        return {"catid_cad": self.catid_cad, "id_cad": self.id_cad, "trs": self.trs.to_json(),
                "bbox": [float(v) for v in self.bbox], "center": [float(v) for v in self.center], "sym": self.sym}


@dataclass
class ScanAnnotation:
    """One scan of a ``full_annotations.json`` and its aligned models."""

    id_scan: str
    trs: Trs
    """Scan frame -> the annotation's world."""
    aligned_models: list[AlignedModel] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"id_scan": self.id_scan, "trs": self.trs.to_json(), "n_aligned_models": len(self.aligned_models),
                "aligned_models": [model.to_json() for model in self.aligned_models]}


def is_annotation(data: Any) -> bool:
    """Whether parsed JSON looks like a Scan2CAD annotation (a list of scans, or one scan), by its keys.

    Only the shape is looked at; :func:`parse_annotations` validates the content.
    """
    if isinstance(data, dict):
        return "aligned_models" in data and "id_scan" in data
    return isinstance(data, list) and bool(data) and all(isinstance(s, dict) and "aligned_models" in s for s in data)


def parse_annotations(data: Any) -> list[ScanAnnotation]:
    """The scans of a parsed ``full_annotations.json`` (a list of scans; one scan object is accepted too).

    Raises ValueError naming the first malformed entry (``scan2cad[0].aligned_models[2].trs.scale``).
    A scan's scale must be uniform: a non-uniform one would shear its models, which no (t, R, s)
    placement can express.
    """
    scans = [data] if isinstance(data, dict) else data
    if not isinstance(scans, list) or not scans:
        raise ValueError(f"scan2cad: expected a non-empty list of scans, got {_brief(data)}")
    parsed, seen = [], set()
    for i, raw in enumerate(scans):
        where = f"scan2cad[{i}]"
        _require_dict(raw, where)
        id_scan = _text(raw.get("id_scan"), f"{where}.id_scan")
        if id_scan in seen:
            raise ValueError(f"{where}.id_scan: {id_scan!r} appears twice")
        seen.add(id_scan)
        trs = _trs(raw.get("trs"), f"{where}.trs")
        if np.ptp(trs.scale) > 1e-6 * trs.scale.max():
            raise ValueError(f"{where}.trs.scale: expected a uniform scale, got {trs.scale.tolist()}")
        models = raw.get("aligned_models")
        if not isinstance(models, list):
            raise ValueError(f"{where}.aligned_models: expected a list, got {_brief(models)}")
        parsed.append(ScanAnnotation(id_scan=id_scan, trs=trs,
                                     aligned_models=[_aligned_model(m, f"{where}.aligned_models[{j}]")
                                                     for j, m in enumerate(models)]))
    return parsed


def select_scan(scans: list[ScanAnnotation], id_scan: str | None) -> ScanAnnotation:
    """The scan named ``id_scan``, or the only one when None; ValueError otherwise."""
    if id_scan is None:
        if len(scans) != 1:
            names = ", ".join(scan.id_scan for scan in scans[:5])
            raise ValueError(f"the annotation holds {len(scans)} scans ({names}{', ...' if len(scans) > 5 else ''}); "
                             "name one with --scan")
        return scans[0]
    for scan in scans:
        if scan.id_scan == id_scan:
            return scan
    raise ValueError(f"no scan {id_scan!r} in the annotation")


def placed_pose(model: AlignedModel, scan_trs: Trs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(translation (3,) m, rotation (4,) w, x, y, z, scale (3,)) of an aligned model in our world,
    the scan frame: t = R_sᵀ(t_w − t_s)/σ, R = R_sᵀ·R_w·A, s = P·s_w/σ (module docstring)."""
    scan_rotation = quat_to_matrix(scan_trs.rotation)
    sigma = float(np.mean(scan_trs.scale))
    translation = scan_rotation.T @ (model.trs.translation - scan_trs.translation) / sigma
    rotation = scan_rotation.T @ quat_to_matrix(model.trs.rotation) @ SHAPENET_TO_OURS
    scale = model.trs.scale[list(AXES_SHAPENET_TO_OURS)] / sigma
    return translation, matrix_to_quat(rotation), scale


def scan_objects(scan: ScanAnnotation) -> list[dict[str, Any]]:
    """A scan's aligned models as objects of recomposition.json (docs/conventions.md), in file order.

    Each also carries what the file says of its model: ``extents`` (3,) (our axes, metres before
    scaling: 2 × bbox) and ``symmetry`` (ours). Ids are the positions in the file, as strings.
    """
    objects = []
    for index, model in enumerate(scan.aligned_models):
        translation, rotation, scale = placed_pose(model, scan.trs)
        objects.append({"id": str(index), "category": catid_to_category(model.catid_cad), "cad_id": model.id_cad,
                        "translation": translation.tolist(), "rotation": rotation.tolist(), "scale": scale.tolist(),
                        "extents": (2 * model.bbox[list(AXES_SHAPENET_TO_OURS)]).tolist(),
                        "symmetry": symmetry_from_name(model.sym)})
    return objects


def aligned_model(category: str, cad_id: str, translation: np.ndarray, rotation: np.ndarray, scale: np.ndarray,
                  extents: np.ndarray, symmetry: str) -> AlignedModel:
    """An object placed in our world as an aligned model of a scan whose trs is W (module docstring):
    t_w = W·t, R_w = W·R·A, s_w = P·s; ``extents`` (3,) our axes, metres, the model's before scaling."""
    if symmetry not in SYMMETRY_NAMES:
        raise ValueError(f"symmetry: expected one of {SYMMETRIES}, got {symmetry!r}")
    translation = _finite(translation, 3, "translation")
    scale, extents = _finite(scale, 3, "scale"), _finite(extents, 3, "extents")
    if np.any(scale <= 0) or np.any(extents <= 0):
        raise ValueError(f"scale and extents must be positive, got {scale.tolist()} and {extents.tolist()}")
    rotation = OURS_TO_SCAN2CAD_WORLD @ quat_to_matrix(_finite(rotation, 4, "rotation")) @ SHAPENET_TO_OURS
    axes = list(AXES_SHAPENET_TO_OURS)
    return AlignedModel(catid_cad=category_to_catid(category), id_cad=cad_id,
                        trs=Trs(translation=OURS_TO_SCAN2CAD_WORLD @ translation, rotation=matrix_to_quat(rotation),
                                scale=scale[axes]),
                        bbox=extents[axes] / 2, center=np.zeros(3), sym=SYMMETRY_NAMES[symmetry])


def export_scan(id_scan: str, objects: list[dict[str, Any]],
                model_info: Callable[[str], tuple[np.ndarray, str]]) -> ScanAnnotation:
    """One scan of objects in recomposition.json form (each with a ``cad_id``), written in our world.

    ``model_info(cad_id)`` gives the catalog model's canonical extents (3,) and symmetry; a
    KeyError from it becomes a ValueError naming the object.
    """
    models = []
    for index, raw in enumerate(objects):
        where = f"objects[{index}]"
        _require_dict(raw, where)
        cad_id = raw.get("cad_id")
        if not isinstance(cad_id, str) or not cad_id:
            raise ValueError(f"{where}: expected a catalog model (cad_id); Scan2CAD names every model by its CAD id, "
                             f"got {_brief(raw)}")
        try:
            extents, symmetry = model_info(cad_id)
        except KeyError as exc:
            raise ValueError(f"{where}: {exc.args[0] if exc.args else cad_id}") from exc
        try:
            models.append(aligned_model(str(raw.get("category", "")), cad_id, raw.get("translation"),
                                        raw.get("rotation", [1.0, 0.0, 0.0, 0.0]), raw.get("scale", [1.0, 1.0, 1.0]),
                                        extents, symmetry))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from exc
    scan_trs = Trs(translation=np.zeros(3), rotation=matrix_to_quat(OURS_TO_SCAN2CAD_WORLD), scale=np.ones(3))
    return ScanAnnotation(id_scan=id_scan, trs=scan_trs, aligned_models=models)


def _aligned_model(raw: Any, where: str) -> AlignedModel:
    _require_dict(raw, where)
    bbox = _finite(raw.get("bbox"), 3, f"{where}.bbox")
    if np.any(bbox <= 0):
        raise ValueError(f"{where}.bbox: expected positive half extents, got {bbox.tolist()}")
    sym = raw.get("sym", "__SYM_NONE")
    try:
        symmetry_from_name(sym)
    except ValueError as exc:
        raise ValueError(f"{where}.sym: {exc}") from exc
    return AlignedModel(catid_cad=_text(raw.get("catid_cad"), f"{where}.catid_cad"),
                        id_cad=_text(raw.get("id_cad"), f"{where}.id_cad"), trs=_trs(raw.get("trs"), f"{where}.trs"),
                        bbox=bbox, center=_finite(raw.get("center", [0.0, 0.0, 0.0]), 3, f"{where}.center"), sym=sym)


def _trs(raw: Any, where: str) -> Trs:
    _require_dict(raw, where)
    rotation = _finite(raw.get("rotation"), 4, f"{where}.rotation")
    norm = float(np.linalg.norm(rotation))
    if not 1e-9 < norm < 1e150:
        raise ValueError(f"{where}.rotation: expected a quaternion of sensible norm, got {rotation.tolist()}")
    scale = _finite(raw.get("scale"), 3, f"{where}.scale")
    if np.any(scale <= 0):
        raise ValueError(f"{where}.scale: expected positive factors, got {scale.tolist()}")
    return Trs(translation=_finite(raw.get("translation"), 3, f"{where}.translation"), rotation=rotation / norm,
               scale=scale)


def _finite(value: Any, size: int, where: str) -> np.ndarray:
    numbers = (isinstance(value, (list, tuple, np.ndarray)) and len(value) == size
               and all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool) and math.isfinite(v)
                       for v in value))
    if not numbers:
        raise ValueError(f"{where}: expected {size} finite numbers, got {_brief(value)}")
    return np.array(value, dtype=np.float64)


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{where}: expected a non-empty string, got {_brief(value)}")
    return value


def _require_dict(value: Any, where: str) -> None:
    if not isinstance(value, dict):
        raise ValueError(f"{where}: expected an object, got {_brief(value)}")


def _brief(value: Any, limit: int = 80) -> str:
    """``repr`` of a value cut to ``limit`` characters, so an error stays one readable line."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."
