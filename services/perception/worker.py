"""The perception worker's logic, without transport: config, request checks, presets, device.

:class:`PerceptionWorker` answers pose and relate requests (paper §4.2-4.3) with the preset
registry's implementations (:mod:`services.perception.presets`), each built on first use and
kept; a request's ``preset`` "" gets the best available one. Requests are checked before any
work: too many objects, duplicate ids, an empty, oversized or non-finite cloud, degenerate boxes
or walls, or an unknown preset raise :class:`common.runtime.BadRequest` (the runtime answers
``bad_request``). Learned presets compare the catalog hash their weights record with the
installed catalog's, read from its index alone (``catalog_dir``; perception never loads meshes):
a difference is a warning naming both hashes, or, when ``strict_catalog``, a refusal
(:func:`common.weights_file.check_catalog`) that fails the requests for that preset. The torch
device is CUDA when present unless configured, and torch gets ``torch_threads`` threads (workers
share their machine with other services); torch is imported only when an implementation that
needs it is first used.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.logs import event
from common.messages import Layout
from common.rpc_messages import PoseReply, PoseRequest, RelateReply, RelateRequest
from common.runtime import BadRequest
from common.torch_device import resolve_device
from services.perception.classical_pose import ClassicalPoseConfig
from services.perception.presets import UnknownPreset, build, choose_preset
from services.perception.relate_classical import RelateClassicalConfig

log = logging.getLogger("services.perception")


@dataclass
class PerceptionConfig:
    """The perception worker's config section (``services.perception``)."""

    classical_pose: ClassicalPoseConfig = field(default_factory=ClassicalPoseConfig)
    """The classical pose estimator."""
    classical_relate: RelateClassicalConfig = field(default_factory=RelateClassicalConfig)
    """The classical relation optimisation."""
    device: str = "auto"
    """Torch device: "auto" (CUDA when present), "cpu", "cuda" or "cuda:N"."""
    torch_threads: int = 1
    """Threads torch may use for CPU work in this worker (more than one only pays on idle cores)."""
    max_objects: int = 512
    """Most objects one request may carry."""
    max_points_per_object: int = 200_000
    """Most points one object's cloud may carry."""
    min_points_per_object: int = 4
    """Fewest points a pose request's cloud needs."""
    catalog_dir: str = ""
    """Catalog whose hash learned weights are checked against ("" = common.catalog.default_catalog_dir());
    only its index.json is read."""
    strict_catalog: bool = False
    """Refuse weights trained on another catalog, or with no catalog index to check them against,
    instead of warning (CatalogMismatch)."""


class PerceptionWorker:
    """Serves pose and relate requests (one per call, from one thread)."""

    def __init__(self, config: PerceptionConfig | None = None):
        self.config = config or PerceptionConfig()
        self.counters: dict[str, int] = {"pose_objects": 0, "relate_objects": 0}
        self._device: str | None = None
        self._implementations: dict[tuple[str, str], Any] = {}

    @property
    def device(self) -> str:
        """The resolved torch device (resolving imports torch and sets its thread count)."""
        if self._device is None:
            self._device = resolve_device(self.config.device, self.config.torch_threads)
            event(log, logging.INFO, "device", device=self._device, threads=max(1, self.config.torch_threads))
        return self._device

    def implementation(self, method: str, requested: str) -> tuple[str, Any]:
        """(preset name, implementation) serving ``method`` for a request's ``preset``."""
        try:
            name = choose_preset(method, requested)
        except UnknownPreset as exc:
            raise BadRequest(str(exc)) from exc
        key = (method, name)
        if key not in self._implementations:
            device = "cpu" if name == "classical" and method == "pose" else self.device
            self._implementations[key] = build(method, name, self.config, device)
            event(log, logging.INFO, "implementation ready", method=method, preset=name, device=device)
        return name, self._implementations[key]

    def pose(self, request: PoseRequest) -> PoseReply:
        """Amodal OBB and shape feature of every object in the request."""
        check_pose_request(request, self.config)
        name, estimator = self.implementation("pose", request.preset)
        started = time.perf_counter()
        results = estimator.estimate(request.objects, request.floor_z)
        self.counters["pose_objects"] += len(results)
        event(log, logging.DEBUG, "pose", preset=name, objects=len(results),
              ms=round((time.perf_counter() - started) * 1e3, 1))
        return PoseReply(results=results, implementation=name)

    def relate(self, request: RelateRequest) -> RelateReply:
        """Refined OBBs, correlations and support pairs (child id, parent id or -1) of the scene graph."""
        check_relate_request(request, self.config)
        name, optimiser = self.implementation("relate", request.preset)
        started = time.perf_counter()
        result = optimiser.relate(request.objects, request.layout)
        ids = np.array([obj.id for obj in request.objects], dtype=np.int64)
        support = np.array([[ids[child], ids[parent] if parent >= 0 else -1]
                            for child, parent in enumerate(result.parents)], dtype=np.int64).reshape(-1, 2)
        self.counters["relate_objects"] += len(ids)
        event(log, logging.DEBUG, "relate", preset=name, objects=len(ids),
              ms=round((time.perf_counter() - started) * 1e3, 1))
        return RelateReply(obbs=result.obbs, object_ids=ids, correlation=result.correlation, support=support,
                           implementation=result.implementation or name)


def _check_ids(ids: list[int]) -> None:
    if len(set(ids)) != len(ids):
        raise BadRequest("objects: ids must be unique")


def check_pose_request(request: PoseRequest, config: PerceptionConfig) -> None:
    """BadRequest unless every object's cloud is (N, 3), finite and within the size limits."""
    if len(request.objects) > config.max_objects:
        raise BadRequest(f"objects: at most {config.max_objects}, got {len(request.objects)}")
    _check_ids([scan.id for scan in request.objects])
    if not np.isfinite(request.floor_z):
        raise BadRequest("floor_z: must be finite")
    for scan in request.objects:
        points = np.asarray(scan.points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise BadRequest(f"object {scan.id}: points must be (N, 3), got {points.shape}")
        if not config.min_points_per_object <= len(points) <= config.max_points_per_object:
            raise BadRequest(f"object {scan.id}: {len(points)} points, expected "
                             f"{config.min_points_per_object}..{config.max_points_per_object}")
        if not np.isfinite(points).all():
            raise BadRequest(f"object {scan.id}: points must be finite")


def check_relate_request(request: RelateRequest, config: PerceptionConfig) -> None:
    """BadRequest unless the boxes and walls are finite and non-degenerate."""
    if len(request.objects) > config.max_objects:
        raise BadRequest(f"objects: at most {config.max_objects}, got {len(request.objects)}")
    _check_ids([obj.id for obj in request.objects])
    for obj in request.objects:
        box = obj.obb
        values = np.concatenate([box.center, box.rotation, box.extents])
        if not np.isfinite(values).all() or np.any(np.asarray(box.extents) <= 0) or np.linalg.norm(box.rotation) < 1e-9:
            raise BadRequest(f"object {obj.id}: its OBB needs a finite centre, a rotation and positive extents")
    _check_layout(request.layout)


def _check_layout(layout: Layout) -> None:
    if not np.isfinite(layout.floor_z) or not np.isfinite(np.asarray(layout.floor)).all():
        raise BadRequest("layout: floor must be finite")
    for index, wall in enumerate(layout.walls):
        ends = np.stack([wall.p0, wall.p1])
        if not np.isfinite(ends).all() or np.linalg.norm(ends[1] - ends[0]) < 1e-6:
            raise BadRequest(f"layout.walls[{index}]: ends must be finite and distinct")
