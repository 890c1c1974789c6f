"""``recompose bench perception``: speed and accuracy of every available perception preset (issue 5).

Data: held-out scans and graphs of test-split rooms (test catalog variants), the ``pose`` and
``scene`` datasets of :mod:`sim.datasets` built with seed 1, ``--split test``, default configs,
under ``$RECOMPOSE_DATA`` (default ``~/.cache/recompose/datasets``) as ``pose_test`` and
``scene_test``; a missing one is built there first (a few minutes). Figures, for every preset of
:data:`services.perception.presets.PRESETS` that is available and offers the method (so learned
presets add theirs, suffixed with their name, once their weights exist):

- ``pose_batch20_ms_<preset>``: median wall time of one pose call on 20 scans (in process);
  ``pose_batch20_ms``: the learned network's first call on 20 scans (n = 1024, CPU, cold: the
  first network call of the process, right after loading the weights; target <= 1000);
- ``obb_iou_<preset>``: mean exact IoU (:func:`common.relations.gravity_box_iou`) of the estimated
  OBB with the GT complete-shape OBB over the held-out scans;
- ``rot_err_deg_<preset>``: mean rotation error, degrees (RE x 100, docs/metrics.md, modulo the model's
  symmetry), with ``rot_err_deg_median_<preset>`` and ``rot_acc20_<preset>`` (share within 20°);
- ``relate_ms_<preset>``: median wall time of one relate call on 20 objects and 8 walls (the
  noisy boxes of the first test graph with 8 walls and >= 20 objects);
- ``pa_before_relate`` and ``pa_after_relate_<preset>``: PA (docs/metrics.md: TE, RE, SE <= 0.2, objects
  paired by identity, so no matching error) of the noisy boxes of the test graphs before and
  after the relate call; the noisy boxes keep their GT facing (``front_known``) and carry the
  classical shape feature (the occupancy descriptor of the graph's partial cloud in the noisy box,
  zeros for an object the scan never saw), which the RGCN reads;
- ``overlap_before_relate`` / ``overlap_after_relate_<preset>`` (mean over objects of the largest
  soft IoU with another box) and ``floating_before_relate`` / ``floating_after_relate_<preset>``
  (mean accumulated support distance, Eq. 3, along the GT support relations, metres);
- the RGCN's figures under the names of issue 7 as well: ``rgcn_ms``, ``pa_after_rgcn``,
  ``overlap_after_rgcn`` and ``floating_after_rgcn`` (the "learned" preset's relate figures).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.catalog import SYMMETRIES
from common.geometry import quat_to_matrix
from common.messages import Layout, Wall
from common.obb import OBB
from common.paths import datasets_dir
from common.relations import boxes_of, gravity_box_iou
from common.rpc_messages import GraphObject, ObjectScan
from services.perception.classical_pose import occupancy_descriptor
from services.perception.presets import PRESETS, build
from services.perception.worker import PerceptionConfig
from sim.metrics import MetricsConfig, rotation_error, scale_error, translation_error

HELD_OUT_SEED = 1
"""Seed of the held-out datasets (the training sets use seed 0)."""
BATCH = 20
"""Objects per timed pose call."""
RELATE_OBJECTS, RELATE_WALLS = 20, 8
"""Size of the timed relate graph."""
RGCN_FIGURES = {"rgcn_ms": "relate_ms_learned", "pa_after_rgcn": "pa_after_relate_learned",
                "overlap_after_rgcn": "overlap_after_relate_learned",
                "floating_after_rgcn": "floating_after_relate_learned"}
"""Issue 7's names of the RGCN's figures -> the learned preset's relate figures."""


def data_root() -> Path:
    """Where the held-out datasets live: ``$RECOMPOSE_DATA`` or ``~/.cache/recompose/datasets``."""
    return datasets_dir()


def held_out(kind: str, n: int) -> list[dict[str, np.ndarray]]:
    """The shards of held-out dataset ``kind`` holding at least ``n`` samples (built when missing)."""
    from sim.datasets.shards import completed_samples, completed_shards, load_shard

    root = data_root() / f"{kind}_test"
    if completed_samples(root) < n:
        from common.catalog import Catalog, CatalogNotFound
        from sim.catalog import ensure_catalog
        from sim.datasets.build import KINDS, build_dataset

        try:  # a built catalog is used as built (a dataset records the hash of the catalog it needs)
            catalog = Catalog.load()
        except CatalogNotFound:
            catalog = ensure_catalog()

        shard_size = KINDS[kind].default_shard_size
        whole_shards = -(-n // shard_size) * shard_size  # so a later, larger build reuses every shard
        build_dataset(kind, root, whole_shards, catalog=catalog, seed=HELD_OUT_SEED, split="test",
                      progress=False)
    shards, count = [], 0
    for path in completed_shards(root):
        shards.append(load_shard(path))
        count += len(shards[-1]["room_seed"])
        if count >= n:
            break
    return shards


def pose_samples(shards: list[dict[str, np.ndarray]], n: int) -> list[tuple[ObjectScan, OBB, str]]:
    """(scan as a request would carry it, GT OBB, symmetry) of the first ``n`` pose samples."""
    from common.catalog import CATEGORIES

    samples = []
    for shard in shards:
        for i in range(len(shard["n_points"])):
            scan = ObjectScan(id=len(samples), points=shard["points"][i, :shard["n_points"][i]],
                              category_scores={CATEGORIES[shard["seg_category"][i]]: float(shard["seg_score"][i])})
            gt = OBB(center=shard["obb_center"][i], rotation=shard["obb_rotation"][i], extents=shard["obb_extents"][i])
            samples.append((scan, gt, SYMMETRIES[shard["symmetry"][i]]))
            if len(samples) == n:
                return samples
    return samples


def graph_inputs(graph: dict[str, np.ndarray]) -> tuple[list[GraphObject], Layout, list[OBB]]:
    """(noisy graph objects, layout, GT boxes) of one unpacked scene graph."""
    from common.catalog import CATEGORIES

    cells = PerceptionConfig().classical_pose.descriptor_cells
    objects, truth = [], []
    for i in range(len(graph["gt_center"])):
        noisy = OBB(center=graph["noisy_center"][i], rotation=graph["noisy_rotation"][i],
                    extents=graph["noisy_extents"][i], front_known=True)
        points = graph["points"][i, :graph["n_points"][i]].astype(np.float64)
        feature = occupancy_descriptor(points, noisy, cells) if len(points) else np.zeros(cells**3, np.float32)
        objects.append(GraphObject(id=i, category=CATEGORIES[graph["category"][i]], obb=noisy, feature=feature))
        truth.append(OBB(center=graph["gt_center"][i], rotation=graph["gt_rotation"][i],
                         extents=graph["gt_extents"][i]))
    walls = [Wall(p0=p0, p1=p1, height=float(graph["wall_height"])) for p0, p1 in zip(graph["wall_p0"], graph["wall_p1"],
                                                                                     strict=True)]
    layout = Layout(floor=graph["floor"], floor_z=float(graph["floor_z"]), walls=walls)
    return objects, layout, truth


def pose_accuracy(predicted: list[OBB], truth: list[OBB], symmetries: list[str]) -> float:
    """PA of boxes against GT boxes paired by index (docs/metrics.md thresholds; categories are given)."""
    threshold = MetricsConfig().pose_threshold
    correct = [max(translation_error(p.center, g.center), rotation_error(p.matrix, g.matrix, s),
                   scale_error(p.extents, g.extents)) <= threshold
               for p, g, s in zip(predicted, truth, symmetries, strict=True)]
    return float(np.mean(correct)) if correct else 0.0


def relation_quality(boxes: list[OBB], truth: list[OBB], floor_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) each box's largest overlap IoU with another box and (N,) its support distance along the GT relations."""
    from services.perception.rgcn.training.evaluate import (
        RoomBoxes,
        RoomTruth,
        floating_distance,
        largest_overlap,
    )

    evaluated, gt = (RoomBoxes(*boxes_of(group)) for group in (boxes, truth))
    return largest_overlap(evaluated), floating_distance(evaluated, RoomTruth(gt, ["none"] * len(truth), floor_z))


def _median_ms(call, repeats: int) -> float:
    call()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append((time.perf_counter() - started) * 1e3)
    return statistics.median(times)


def pose_figures(name: str, estimator: Any, samples: list[tuple[ObjectScan, OBB, str]], repeats: int) -> dict:
    """Timing and accuracy figures of one pose implementation."""
    scans = [scan for scan, _, _ in samples]
    figures: dict[str, float] = {
        f"pose_batch20_ms_{name}": _median_ms(lambda: estimator.estimate(scans[:BATCH], 0.0), repeats)}
    results = [r for start in range(0, len(scans), BATCH) for r in estimator.estimate(scans[start:start + BATCH], 0.0)]
    ious = [gravity_box_iou(r.obb, gt) for r, (_, gt, _) in zip(results, samples, strict=True)]
    errors = np.array([rotation_error(r.obb.matrix, quat_to_matrix(gt.rotation), symmetry) * 100
                       for r, (_, gt, symmetry) in zip(results, samples, strict=True)])
    figures.update({f"obb_iou_{name}": float(np.mean(ious)), f"rot_err_deg_{name}": float(errors.mean()),
                    f"rot_err_deg_median_{name}": float(np.median(errors)),
                    f"rot_acc20_{name}": float(np.mean(errors <= 20))})
    return figures


def cold_pose_ms(config: PerceptionConfig, scans: list[ObjectScan]) -> float:
    """Wall time of the first pose call of a freshly loaded learned network on CPU, before any other."""
    estimator = build("pose", "learned", config, "cpu")
    started = time.perf_counter()
    estimator.estimate(scans, 0.0)
    return (time.perf_counter() - started) * 1e3


def timed_graph(graphs: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray] | None:
    """The first graph with RELATE_WALLS walls and at least RELATE_OBJECTS objects."""
    return next((g for g in graphs if len(g["wall_p0"]) == RELATE_WALLS and len(g["gt_center"]) >= RELATE_OBJECTS),
                None)


def relate_figures(name: str, optimiser: Any, graphs: list[dict[str, np.ndarray]],
                   timed: dict[str, np.ndarray] | None, repeats: int) -> dict:
    """Timing on the 20-object, 8-wall graph ``timed`` and PA after relating every graph of ``graphs``."""
    figures: dict[str, float] = {}
    if timed is not None:
        objects, layout, _ = graph_inputs(timed)
        figures[f"relate_ms_{name}"] = _median_ms(lambda: optimiser.relate(objects[:RELATE_OBJECTS], layout), repeats)
    after, overlap, floating = [], [], []
    for graph in graphs:
        objects, layout, truth = graph_inputs(graph)
        refined = optimiser.relate(objects, layout).obbs
        after.append(pose_accuracy(refined, truth, [SYMMETRIES[s] for s in graph["symmetry"]]))
        quality = relation_quality(refined, truth, layout.floor_z)
        overlap.append(quality[0])
        floating.append(quality[1])
    figures[f"pa_after_relate_{name}"] = float(np.mean(after))
    figures[f"overlap_after_relate_{name}"] = float(np.concatenate(overlap).mean())
    figures[f"floating_after_relate_{name}"] = float(np.concatenate(floating).mean())
    return figures


def run(quick: bool = False) -> dict[str, float | int | str]:
    """Every available preset's pose and relate figures on the held-out data (module docstring)."""
    import torch

    from sim.datasets.scene import unpack_graph

    config = PerceptionConfig()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    torch.set_num_threads(config.torch_threads)
    n_scans, n_graphs, repeats = (200, 10, 3) if quick else (1000, 50, 5)
    samples = pose_samples(held_out("pose", n_scans), n_scans)
    loaded = [unpack_graph(shard, i) for shard in held_out("scene", n_graphs) for i in range(len(shard["room_seed"]))]
    graphs, timed = loaded[:n_graphs], timed_graph(loaded)
    figures: dict[str, float | int | str] = {"device": device, "torch_threads": config.torch_threads,
                                             "held_out_scans": len(samples), "held_out_graphs": len(graphs)}
    before = []
    for graph in graphs:
        objects, _, truth = graph_inputs(graph)
        before.append(pose_accuracy([o.obb for o in objects], truth, [SYMMETRIES[s] for s in graph["symmetry"]]))
    figures["pa_before_relate"] = float(np.mean(before))
    quality = [relation_quality([o.obb for o in graph_inputs(g)[0]], graph_inputs(g)[2], float(g["floor_z"]))
               for g in graphs]
    figures["overlap_before_relate"] = float(np.concatenate([q[0] for q in quality]).mean())
    figures["floating_before_relate"] = float(np.concatenate([q[1] for q in quality]).mean())
    if PRESETS["learned"].available("pose"):
        figures["pose_batch20_ms"] = cold_pose_ms(config, [scan for scan, _, _ in samples[:BATCH]])
    for name, preset in PRESETS.items():
        if preset.offers("pose") and preset.available("pose"):
            figures.update(pose_figures(name, build("pose", name, config, device), samples, repeats))
        if preset.offers("relate") and preset.available("relate"):
            figures.update(relate_figures(name, build("relate", name, config, device), graphs, timed, repeats))
    figures.update({alias: figures[key] for alias, key in RGCN_FIGURES.items() if key in figures})
    return {key: round(value, 4) if isinstance(value, float) else value for key, value in figures.items()}
