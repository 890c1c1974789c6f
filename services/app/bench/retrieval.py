"""``recompose bench retrieval``: speed and held-out accuracy of every available retrieval preset (issue 8).

Data: held-out scans of test-split catalog models (never scanned for training), the ``pose``
dataset of :mod:`sim.datasets` built with seed 1, ``--split test`` under ``$RECOMPOSE_DATA`` as
``pose_test`` (:func:`services.app.bench.perception.held_out` builds it when missing), against the
default catalog (the one the dataset was built from). Each scan is queried with the box a pose
estimate would give: the GT complete-shape box with its centre shifted (3 % of the extents, per
axis), its yaw off (3°) and its extents off (5 %, log), its axes relabelled by a random quarter
turn and ``front_known`` false, and the segmenter's category vote as the prior. Figures, for
every available preset (``classical``; ``learned`` and ``no-geo`` once weights exist):

- ``top1_category_acc_<preset>`` / ``top1_model_acc_<preset>``: share of scans whose retrieved
  model has the GT category / is the GT model (retrieval searches the whole catalog);
- ``chamfer_<preset>`` (mean) and ``chamfer_median_<preset>``: the chamfer distance of docs/metrics.md (m²,
  10k surface samples each) between the retrieved model at its estimated placement and the GT
  model at the GT pose; ``re_acc20_<preset>``: share with RE <= 0.2 (modulo symmetry);
- ``top1_category_acc_<preset>_no_prior``: the same without the category vote (shape alone);
- ``retrieve_ms_per_object``: the full pipeline of the default preset (``learned`` with weights),
  in process on CPU, median over batches of BATCH objects, per object (target <= 200); also per
  preset as ``retrieve_ms_per_object_<preset>``;
- ``query_ms_1k`` / ``query_ms_10k``: one query's top-k (4 yaw turns' embeddings against the
  index, best turn per model, ``argpartition``) over 1,000 / 10,000 random unit embeddings
  (target <= 20 ms at 10k).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import numpy as np

from common.catalog import CATEGORIES, SYMMETRIES, Catalog
from common.geometry import quat_to_matrix
from common.obb import OBB
from services.app.bench.perception import held_out
from services.retrieval.index import similarities, top_k_of_scores
from services.retrieval.presets import PRESETS, build_retrievers, default_preset
from services.retrieval.retriever import ScanQuery
from services.retrieval.worker import RetrievalConfig, load_resources
from sim.metrics import chamfer_distance, rotation_error

BATCH = 20
"""Objects per timed retrieve call."""
CHAMFER_SAMPLES = 10000
"""Surface samples per model in the chamfer distance (docs/metrics.md)."""


@dataclass
class HeldOutScan:
    """One held-out query and its ground truth."""

    query: ScanQuery
    cad_id: str
    category: str
    rotation: np.ndarray
    """GT rotation (3, 3)."""
    scale: np.ndarray
    translation: np.ndarray
    symmetry: str


def pose_estimate_box(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray,
                      rng: np.random.Generator) -> OBB:
    """The GT box perturbed as a pose estimate would be, axes relabelled, front unknown."""
    turn = int(rng.integers(4))
    yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0])) + turn * np.pi / 2 + rng.normal(0, np.radians(3))
    relabelled = extents[[1, 0, 2]] if turn % 2 else extents
    return OBB.from_yaw(center + rng.normal(0, 0.03, 3) * extents, yaw,
                        relabelled * np.exp(rng.normal(0, 0.05, 3)), front_known=False)


def held_out_scans(catalog: Catalog, n: int, seed: int = 0) -> list[HeldOutScan]:
    """The first ``n`` held-out scans as queries (module docstring)."""
    rng = np.random.default_rng(seed)
    scans = []
    for shard in held_out("pose", n):
        for i in range(len(shard["n_points"])):
            rotation = quat_to_matrix(shard["obb_rotation"][i])
            model = catalog.get(str(shard["cad_id"][i]))
            box = pose_estimate_box(shard["obb_center"][i], rotation, shard["obb_extents"][i], rng)
            votes = {CATEGORIES[shard["seg_category"][i]]: float(shard["seg_score"][i])}
            query = ScanQuery(points=shard["points"][i, :shard["n_points"][i]].astype(np.float64), obb=box,
                              category_scores=votes)
            scans.append(HeldOutScan(query=query, cad_id=model.id, category=model.category, rotation=rotation,
                                     scale=shard["obb_extents"][i] / np.asarray(model.extents),
                                     translation=shard["obb_center"][i], symmetry=SYMMETRIES[shard["symmetry"][i]]))
            if len(scans) == n:
                return scans
    return scans


def accuracy(retriever, scans: list[HeldOutScan], catalog: Catalog, prior: bool) -> dict[str, float]:
    """Category / model accuracy, chamfer and RE figures of ``retriever`` on ``scans``."""
    queries = [s.query if prior else ScanQuery(s.query.points, s.query.obb, {}) for s in scans]
    results = [r for start in range(0, len(queries), BATCH) for r in retriever.retrieve(queries[start:start + BATCH])]
    figures = {"category": np.mean([r.category == s.category for r, s in zip(results, scans, strict=True)]),
               "model": np.mean([r.cad_id == s.cad_id for r, s in zip(results, scans, strict=True)])}
    if prior:
        chamfers, rotation_errors = [], []
        for result, scan in zip(results, scans, strict=True):
            gt = (catalog.surface_points(scan.cad_id, CHAMFER_SAMPLES) * scan.scale) @ scan.rotation.T + scan.translation
            chamfers.append(chamfer_distance(gt, result.placement.world_points(
                catalog.surface_points(result.cad_id, CHAMFER_SAMPLES))))
            rotation_errors.append(rotation_error(result.placement.rotation, scan.rotation, scan.symmetry))
        figures.update(chamfer=float(np.mean(chamfers)), chamfer_median=float(np.median(chamfers)),
                       re_acc20=float(np.mean(np.array(rotation_errors) <= 0.2)))
    return {name: float(value) for name, value in figures.items()}


def retrieve_ms_per_object(retriever, scans: list[HeldOutScan], repeats: int) -> float:
    """Median over ``repeats`` batches of BATCH held-out objects of the wall time per object, ms."""
    queries = [s.query for s in scans]
    retriever.retrieve(queries[:2])  # warm-up (first torch call, caches)
    times = []
    for repeat in range(repeats):
        batch = [queries[(repeat * BATCH + i) % len(queries)] for i in range(BATCH)]
        started = time.perf_counter()
        retriever.retrieve(batch)
        times.append((time.perf_counter() - started) * 1e3 / BATCH)
    return statistics.median(times)


def query_ms(n_models: int, dimension: int, k: int, repeats: int, seed: int = 0) -> float:
    """Median time (ms) of one query's top-k over ``n_models`` random unit embeddings (4 turns, best per model)."""
    rng = np.random.default_rng(seed)
    index = rng.normal(size=(n_models, dimension)).astype(np.float32)
    index /= np.linalg.norm(index, axis=1, keepdims=True)
    turns = rng.normal(size=(repeats, 4, dimension)).astype(np.float32)
    turns /= np.linalg.norm(turns, axis=2, keepdims=True)
    times = []
    for query in turns:
        started = time.perf_counter()
        top_k_of_scores(similarities(query, index).max(axis=0)[None], k)
        times.append((time.perf_counter() - started) * 1e3)
    return statistics.median(times)


def run(quick: bool = False) -> dict[str, float | int | str]:
    """The figures of the module docstring."""
    import torch

    torch.set_num_threads(2)
    config = RetrievalConfig(device="cpu")
    catalog, resources = load_resources(config)
    retrievers = build_retrievers(resources)
    scans = held_out_scans(catalog, 60 if quick else 400)
    figures: dict[str, float | int | str] = {"held_out_scans": len(scans), "catalog_models": len(catalog.models),
                                             "top_k": config.learned.top_k}
    for name, retriever in retrievers.items():
        for key, value in accuracy(retriever, scans, catalog, prior=True).items():
            figures[f"top1_{key}_acc_{name}" if key in ("category", "model") else f"{key}_{name}"] = value
        for key, value in accuracy(retriever, scans, catalog, prior=False).items():
            figures[f"top1_{key}_acc_{name}_no_prior"] = value
        figures[f"retrieve_ms_per_object_{name}"] = retrieve_ms_per_object(retriever, scans, 3 if quick else 8)
    default = default_preset(resources)
    figures["retrieve_preset"] = default
    figures["retrieve_ms_per_object"] = figures[f"retrieve_ms_per_object_{default}"]
    dimension = resources.network.config.latent_dim if resources.network is not None else 128
    for label, size in (("1k", 1000), ("10k", 10000)):
        figures[f"query_ms_{label}"] = query_ms(size, dimension, config.learned.top_k, 50 if quick else 200)
    figures["presets"] = ",".join(name for name in PRESETS if name in retrievers)
    return figures
