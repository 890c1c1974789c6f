"""Serving the RGCN: boxes, shape features and a layout -> refined boxes and correlations (paper §4.3).

:class:`RGCNRelator` wraps a trained network: it builds the scene graph of the request's objects
and layout (:mod:`services.perception.rgcn.scene_graph`), runs the network once (eval mode, no
randomness) and maps the refined boxes back to the world frame; the correlation confidences are
the sigmoids of the network's symmetric pair logits with 1 on the diagonal (as Eq. 9 has).

Weights files (``services/perception/weights/rgcn.pt``, next to ``RGCN_MODEL_CARD.md``) are plain
dicts loadable with ``torch.load(weights_only=True)``: format, version, the network config
(which fixes the shape-feature size the network was trained on), the state dict and metadata
(catalog hash, data, steps, held-out figures). The preset builder checks that catalog hash
against the installed catalog's index (:func:`common.weights_file.check_catalog`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from common.catalog import CATEGORIES, installed_hash
from common.geometry import matrix_to_quat
from common.messages import Layout
from common.obb import OBB
from common.relations import boxes_of, support_parents
from common.rpc_messages import GraphObject
from common.weights_file import check_catalog, load_network, save_network
from services.perception.relate_classical import ClassicalRelate, RelateResult, layout_walls
from services.perception.rgcn.scene_graph import Room, build_scene_graph, collate

if TYPE_CHECKING:
    from services.perception.rgcn.net import RGCN

WEIGHTS_FORMAT = "recompose-rgcn"
WEIGHTS_VERSION = 1
SHIPPED_RGCN_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "rgcn.pt"
"""The RGCN weights shipped inside the package."""

log = logging.getLogger("services.perception")


class FeatureMismatch(ValueError):
    """The request's shape features are not the kind the network was trained on."""


def save_rgcn(path: Path | str, network: RGCN, metadata: dict[str, Any]) -> None:
    """Write ``network`` and ``metadata`` to ``path`` atomically (temporary file, then rename)."""
    save_network(path, WEIGHTS_FORMAT, WEIGHTS_VERSION, network, metadata)


def load_rgcn(path: Path | str = SHIPPED_RGCN_WEIGHTS, device: str = "cpu") -> tuple[RGCN, dict[str, Any]]:
    """The network (eval mode, on ``device``) and metadata of a weights file."""
    from services.perception.rgcn.net import RGCN, RGCNConfig

    return load_network(path, WEIGHTS_FORMAT, WEIGHTS_VERSION, lambda config: RGCN(RGCNConfig.from_json(config)), device)


@dataclass
class RefinedRoom:
    """Refined boxes (world frame) and pairwise correlations."""

    center: np.ndarray
    """(N, 3) metres."""
    rotation: np.ndarray
    """(N, 3, 3)."""
    extents: np.ndarray
    """(N, 3) metres."""
    correlation: np.ndarray
    """(N, N) float32 in [0, 1], symmetric, 1 on the diagonal."""


class RGCNRelator:
    """A trained RGCN ready to refine rooms."""

    def __init__(self, network: RGCN, metadata: dict[str, Any] | None = None, device: str = "cpu"):
        self.network = network.to(device).eval()
        self.metadata = metadata or {}
        self.device = device

    @classmethod
    def load(cls, path: Path | str = SHIPPED_RGCN_WEIGHTS, device: str = "cpu") -> RGCNRelator:
        network, metadata = load_rgcn(path, device)
        return cls(network, metadata, device)

    @property
    def feature_dim(self) -> int:
        return self.network.config.graph.feature_dim

    def refine(self, room: Room) -> RefinedRoom:
        """Refine the boxes of ``room`` (world frame) and score every object pair."""
        import torch

        count = len(room.center)
        if room.feature.shape != (count, self.feature_dim):
            raise FeatureMismatch(f"features: the RGCN was trained on ({count}, {self.feature_dim}) shape features, "
                                  f"got {room.feature.shape}")
        if count == 0:
            return RefinedRoom(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 0), np.float32))
        graph = build_scene_graph(room, self.network.config.graph)
        with torch.no_grad():
            output = self.network(collate([graph]).to(self.device))
        correlation = torch.sigmoid(output.correlation_logit[0]).cpu().numpy().astype(np.float32)
        np.fill_diagonal(correlation, 1.0)
        return RefinedRoom(center=output.center[0].double().cpu().numpy() + graph.origin,
                            rotation=output.rotation[0].double().cpu().numpy(),
                            extents=output.extents[0].double().cpu().numpy(), correlation=correlation)


def graph_room(objects: Sequence[GraphObject], layout: Layout, feature_dim: int) -> Room:
    """The :class:`Room` of a relate request's objects and layout (FeatureMismatch unless every
    object carries a (``feature_dim``,) shape feature)."""
    wrong = [obj.id for obj in objects if np.shape(obj.feature) != (feature_dim,)]
    if wrong:
        raise FeatureMismatch(f"objects {wrong[:5]}: expected ({feature_dim},) shape features, got "
                              f"{np.shape(objects[0].feature) if objects else ()}")
    center, rotation, extents = boxes_of([obj.obb for obj in objects])
    features = np.stack([np.asarray(obj.feature, np.float32) for obj in objects]) if objects else \
        np.zeros((0, feature_dim), np.float32)
    categories = np.array([CATEGORIES.index(obj.category) if obj.category in CATEGORIES else -1 for obj in objects],
                          dtype=np.int64)
    return Room(center=center, rotation=rotation, extents=extents, feature=features, category=categories,
                walls=layout_walls(layout), floor=np.asarray(layout.floor, dtype=np.float64).reshape(-1, 2),
                floor_z=float(layout.floor_z))


class RGCNRelation:
    """The ``relate`` method of the "learned" preset: the RGCN, or the classical optimisation for
    requests whose shape features are not the kind the network was trained on (then the result
    says ``implementation="classical"``)."""

    def __init__(self, relator: RGCNRelator, fallback: ClassicalRelate):
        self.relator = relator
        self.fallback = fallback

    @classmethod
    def from_config(cls, config, device: str, weights: Path = SHIPPED_RGCN_WEIGHTS) -> RGCNRelation:
        """From a :class:`services.perception.worker.PerceptionConfig`: its classical settings serve
        the fallback, and the weights' catalog hash is checked against its ``catalog_dir`` (a
        warning, or CatalogMismatch if ``strict_catalog``)."""
        relator = RGCNRelator.load(weights, device)
        check_catalog(weights, relator.metadata.get("catalog_hash"), installed_hash(config.catalog_dir),
                      config.strict_catalog, log)
        return cls(relator, ClassicalRelate(config.classical_relate, device))

    def relate(self, objects: Sequence[GraphObject], layout: Layout) -> RelateResult:
        try:
            room = graph_room(objects, layout, self.relator.feature_dim)
        except FeatureMismatch:
            result = self.fallback.relate([obj.obb for obj in objects], layout)
            result.implementation = "classical"
            return result
        refined = self.relator.refine(room)
        quaternions = matrix_to_quat(refined.rotation) if len(objects) else np.zeros((0, 4))
        obbs = [OBB(center=refined.center[i], rotation=quaternions[i], extents=refined.extents[i],
                    front_known=objects[i].obb.front_known) for i in range(len(objects))]
        parents = support_parents(refined.center, refined.rotation, refined.extents)
        return RelateResult(obbs=obbs, correlation=refined.correlation, parents=parents, losses={})
