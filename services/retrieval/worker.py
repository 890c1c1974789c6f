"""The retrieval worker's logic, without transport: config, catalog, weights, request checks.

:class:`RetrievalWorker` loads the catalog (``catalog_dir``, default
:func:`common.catalog.default_catalog_dir`), its model bank (cached per catalog hash) and, when
weights are there (the shipped ones unless configured; ``weights: none`` for classical only),
the networks and the catalog's embedding index (cached per catalog and weights hash). Weights
trained on another catalog (the hash they record is not the loaded catalog's, which covers its
meshes) are used with a warning naming both hashes, or refused when ``strict_catalog``
(:func:`common.weights_file.check_catalog`); a catalog holding categories the shipped networks were
not trained on (an imported one) is searched by shape for them, with a warning. It
answers retrieve requests with the preset registry's implementations (:mod:`.presets`), each
built on first use. Requests are checked before any work: a catalog hash other than the one
loaded, an unknown or unavailable preset, too many objects, duplicate ids, or an object whose
cloud is empty, non-finite or misses its box, or whose box is not finite with positive extents,
raise :class:`common.runtime.BadRequest` (answered ``bad_request``). Torch is imported only with
weights; its device is CUDA when present unless configured.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.catalog import Catalog, untrained_category_warning
from common.geometry import matrix_to_quat
from common.logs import event
from common.messages import Candidate, PlacedObject
from common.rpc_messages import RetrieveReply, RetrieveRequest
from common.runtime import BadRequest
from common.torch_device import resolve_device
from common.weights_file import check_catalog
from services.retrieval.learned import LearnedConfig
from services.retrieval.model_bank import ModelBank, ModelBankConfig, default_cache_dir
from services.retrieval.presets import (
    PRESETS,
    RetrievalResources,
    Retriever,
    available_presets,
    default_preset,
)
from services.retrieval.retriever import ClassicalConfig, Retrieval, ScanQuery, check_query
from services.retrieval.weights import SHIPPED_WEIGHTS, weights_hash

log = logging.getLogger("services.retrieval")

NO_WEIGHTS = "none"
"""The ``weights`` value that runs without networks (classical only)."""


@dataclass
class RetrievalConfig:
    """The retrieval worker's config section (``services.retrieval``)."""

    catalog_dir: str = ""
    """Catalog root ("" = common.catalog.default_catalog_dir())."""
    cache_dir: str = ""
    """Where the model bank and embedding index are cached ("" = <catalog root>/retrieval)."""
    weights: str = ""
    """Weights file ("" = the shipped services/retrieval/weights/retrieval.pt if present; "none" = none)."""
    strict_catalog: bool = False
    """Refuse weights trained on another catalog (CatalogMismatch) instead of warning."""
    device: str = "auto"
    """Torch device: "auto" (CUDA when present), "cpu", "cuda" or "cuda:N"."""
    torch_threads: int = 2
    """Threads torch may use for CPU work in this worker."""
    max_objects: int = 512
    """Most objects one request may carry."""
    max_points_per_object: int = 200_000
    """Most points one object's cloud may carry."""
    bank: ModelBankConfig = field(default_factory=ModelBankConfig)
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    learned: LearnedConfig = field(default_factory=LearnedConfig)


def resolve_weights(configured: str) -> Path | None:
    """The weights file to load, or None (classical only)."""
    if configured == NO_WEIGHTS:
        return None
    if configured:
        path = Path(configured).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"retrieval weights {path} not found")
        return path
    return SHIPPED_WEIGHTS if SHIPPED_WEIGHTS.is_file() else None


def cache_dir_of(config: RetrievalConfig, catalog: Catalog) -> Path:
    """The configured cache directory, or the catalog's default one."""
    return Path(config.cache_dir).expanduser() if config.cache_dir else default_cache_dir(catalog)


def prepare_catalog(catalog: Catalog, config: RetrievalConfig | None = None) -> str:
    """Build what retrieval caches per catalog — the model bank and, with weights, the embedding
    index — unless it is up to date (``recompose catalog build`` calls this); a one-line summary."""
    config = config or RetrievalConfig()
    cache_dir = cache_dir_of(config, catalog)
    bank = ModelBank.load_or_compute(catalog, cache_dir, config.bank)
    weights_path = resolve_weights(config.weights)
    if weights_path is None:
        return f"retrieval: model bank of {len(bank.ids)} models in {cache_dir}; no weights, so no embedding index"
    from services.retrieval.index import load_or_build_index
    from services.retrieval.weights import load_weights

    network, metadata = load_weights(weights_path)
    check_catalog(weights_path, metadata.get("catalog_hash"), catalog.hash, config.strict_catalog, log)
    _, built = load_or_build_index(bank, network, weights_hash(weights_path), cache_dir)
    return (f"retrieval: model bank and embedding index of {len(bank.ids)} models in {cache_dir} "
            f"({'built' if built else 'up to date'}; weights {weights_hash(weights_path)})")


def load_resources(config: RetrievalConfig) -> tuple[Catalog, RetrievalResources]:
    """The catalog and everything the presets are built from; a catalog with categories the shipped
    networks were not trained on is used with a warning saying what that costs
    (:func:`common.catalog.untrained_category_warning`)."""
    catalog = Catalog.load(Path(config.catalog_dir).expanduser() if config.catalog_dir else None)
    warning = untrained_category_warning(catalog.categories)
    if warning:
        event(log, logging.WARNING, warning, catalog=catalog.hash)
    cache_dir = cache_dir_of(config, catalog)
    bank = ModelBank.load_or_compute(catalog, cache_dir, config.bank)
    resources = RetrievalResources(bank=bank, classical=config.classical, learned=config.learned)
    weights_path = resolve_weights(config.weights)
    if weights_path is not None:
        from services.retrieval.index import load_or_build_index
        from services.retrieval.weights import load_weights

        resources.device = resolve_device(config.device, config.torch_threads)
        resources.network, metadata = load_weights(weights_path, resources.device)
        check_catalog(weights_path, metadata.get("catalog_hash"), catalog.hash, config.strict_catalog, log)
        resources.index, built = load_or_build_index(bank, resources.network, weights_hash(weights_path), cache_dir,
                                                     resources.device)
        event(log, logging.INFO, "embedding index", built=built, models=len(bank.ids))
    return catalog, resources


def placed_object(object_id: int, retrieval: Retrieval) -> PlacedObject:
    """The wire form of one retrieval."""
    placement = retrieval.placement
    return PlacedObject(id=object_id, category=retrieval.category, cad_id=retrieval.cad_id,
                        translation=np.asarray(placement.translation, dtype=np.float64),
                        rotation=matrix_to_quat(placement.rotation), scale=np.asarray(placement.scale, dtype=np.float64),
                        obb=retrieval.box, score=retrieval.score,
                        candidates=[Candidate(cad_id=cad_id, score=score) for cad_id, score in retrieval.runner_ups])


class RetrievalWorker:
    """Serves retrieve requests (one per call, from one thread)."""

    def __init__(self, config: RetrievalConfig | None = None):
        self.config = config or RetrievalConfig()
        self.catalog, self.resources = load_resources(self.config)
        self.presets = available_presets(self.resources)
        self.default = default_preset(self.resources)
        self._retrievers: dict[str, Retriever] = {}
        event(log, logging.INFO, "ready", catalog=self.catalog.hash, models=len(self.catalog.models),
              presets=",".join(self.presets), default=self.default)

    def retriever(self, requested: str) -> Retriever:
        """The implementation of a request's ``preset`` ("" = the default), built on first use."""
        name = requested or self.default
        if name not in PRESETS:
            raise BadRequest(f"preset: unknown {name!r}; known: {', '.join(PRESETS)}")
        if name not in self.presets:
            raise BadRequest(f"preset {name!r} needs retrieval weights, which this worker has not loaded")
        if name not in self._retrievers:
            self._retrievers[name] = PRESETS[name].build(self.resources)
        return self._retrievers[name]

    def retrieve(self, request: RetrieveRequest) -> RetrieveReply:
        """A placed catalog model for every query, in request order."""
        self.check(request)
        retriever = self.retriever(request.preset)
        queries = [ScanQuery(points=np.asarray(q.scan.points, dtype=np.float64), obb=q.obb,
                             category_scores=dict(q.scan.category_scores)) for q in request.queries]
        started = time.perf_counter()
        try:
            results = retriever.retrieve(queries)
        except ValueError as exc:
            raise BadRequest(str(exc)) from exc
        event(log, logging.DEBUG, "retrieve", preset=retriever.name, objects=len(results),
              ms=round((time.perf_counter() - started) * 1e3, 1))
        return RetrieveReply(objects=[placed_object(q.scan.id, r) for q, r in zip(request.queries, results, strict=True)],
                             implementation=retriever.name)

    def check(self, request: RetrieveRequest) -> None:
        """BadRequest for a request this worker cannot serve (module docstring)."""
        if request.catalog and request.catalog != self.catalog.hash:
            raise BadRequest(f"catalog: this worker holds catalog {self.catalog.hash}, the request expects {request.catalog}")
        if len(request.queries) > self.config.max_objects:
            raise BadRequest(f"queries: at most {self.config.max_objects}, got {len(request.queries)}")
        ids = [q.scan.id for q in request.queries]
        if len(set(ids)) != len(ids):
            raise BadRequest("queries: object ids must be unique")
        for query in request.queries:
            if len(query.scan.points) > self.config.max_points_per_object:
                raise BadRequest(f"object {query.scan.id}: {len(query.scan.points)} points, at most "
                                 f"{self.config.max_points_per_object}")
            try:
                check_query(ScanQuery(points=query.scan.points, obb=query.obb))
            except ValueError as exc:
                raise BadRequest(f"object {query.scan.id}: {exc}") from exc
