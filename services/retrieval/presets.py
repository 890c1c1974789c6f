"""The retrieval presets a request may name (one registry, no branches).

- ``classical``: occupancy-only matching over the prior's categories, then ICP (needs no weights);
- ``learned``: embedding top-k over the whole catalog, decoded-occupancy matching, ICP (Fig. 7);
- ``no-geo``: the ablation of paper §6.5 — embedding top-1 only, fitted to the box, no matching, no ICP.

A request's ``preset`` "" means the best available: ``learned`` when weights are loaded, else
``classical``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol

from services.retrieval.model_bank import ModelBank
from services.retrieval.retriever import ClassicalConfig, ClassicalRetriever, Retrieval, ScanQuery

if TYPE_CHECKING:
    from services.retrieval.index import CatalogIndex
    from services.retrieval.learned import LearnedConfig
    from services.retrieval.networks import RetrievalNetwork


class Retriever(Protocol):
    """What every preset builds."""

    name: str

    def retrieve(self, queries: list[ScanQuery]) -> list[Retrieval]: ...


@dataclass
class RetrievalResources:
    """What presets are built from: the model bank, and the networks with their index when loaded."""

    bank: ModelBank
    classical: ClassicalConfig
    learned: LearnedConfig | None = None
    network: RetrievalNetwork | None = None
    index: CatalogIndex | None = None
    device: str = "cpu"


def _classical(resources: RetrievalResources) -> Retriever:
    return ClassicalRetriever(resources.bank, resources.classical)


def _learned(geometric: bool) -> Callable[[RetrievalResources], Retriever]:
    def build(resources: RetrievalResources) -> Retriever:
        from services.retrieval.learned import LearnedRetriever

        config = replace(resources.learned, geometric=geometric)
        return LearnedRetriever(resources.bank, resources.network, resources.index, config, resources.device)

    return build


@dataclass(frozen=True)
class Preset:
    """One named implementation of ``retrieve``."""

    build: Callable[[RetrievalResources], Retriever]
    needs_weights: bool
    description: str


PRESETS: dict[str, Preset] = {
    "classical": Preset(_classical, False, "occupancy-only matching over the prior's categories + ICP"),
    "learned": Preset(_learned(True), True, "embedding top-k, decoded-occupancy matching (Eq. 12) + ICP"),
    "no-geo": Preset(_learned(False), True, "ablation: embedding top-1 fitted to the box, no matching, no ICP"),
}
"""Preset name -> how to build it."""


def available_presets(resources: RetrievalResources) -> list[str]:
    """The presets ``resources`` can build."""
    return [name for name, preset in PRESETS.items() if resources.network is not None or not preset.needs_weights]


def default_preset(resources: RetrievalResources) -> str:
    """The best available preset: ``learned`` with weights, else ``classical``."""
    return "learned" if "learned" in available_presets(resources) else "classical"


def build_retrievers(resources: RetrievalResources) -> dict[str, Retriever]:
    """Every available preset, built."""
    return {name: PRESETS[name].build(resources) for name in available_presets(resources)}
