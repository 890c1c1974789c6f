"""Segmentation implementations by name: the preset registry behind a request's ``preset`` (issue 14).

``learned`` is the trained network (:mod:`services.segmentation.learned`, the shipped weights or
the configured ``weights``), ``classical`` the learning-free segmenter
(:mod:`services.segmentation.classical`), ``model`` a user's exported TorchScript or ONNX model
(:mod:`services.segmentation.exported`, only when ``model_file`` is configured). A request's
``preset`` "" picks the highest-ranked available one, so a configured model becomes the default,
then the network when its weights are installed, then the classical segmenter.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from services.segmentation.instances import Segmenter

if TYPE_CHECKING:
    from services.segmentation.worker import SegmentationConfig

log = logging.getLogger("services.segmentation")


@dataclass(frozen=True)
class Preset:
    """One segmentation implementation."""

    rank: int
    """Preference when a request names no preset: the highest-ranked available one serves it."""
    build: Callable[[SegmentationConfig, str], Segmenter]
    """Builds the segmenter from the service config and a torch device ("cpu", "cuda")."""
    available: Callable[[SegmentationConfig], bool] = lambda config: True
    """Whether it can be built here (e.g. its weights are installed)."""
    why_not: Callable[[SegmentationConfig], str] = lambda config: ""
    """What is missing when it is not available."""


def weights_path(config: SegmentationConfig) -> Path:
    """The network weights the learned preset loads: ``weights``, or the shipped ones."""
    from services.segmentation.learned import SHIPPED_WEIGHTS

    return Path(config.weights).expanduser() if config.weights else SHIPPED_WEIGHTS


def build_learned(config: SegmentationConfig, device: str) -> Segmenter:
    """The trained network, its weights' catalog hash checked against the installed catalog's."""
    from common.catalog import installed_hash
    from common.weights_file import check_catalog
    from services.segmentation.grouping import GroupingConfig
    from services.segmentation.learned import HeadsSegmenter, NetworkHeads, load_weights

    path = weights_path(config)
    network, metadata = load_weights(path, device)
    check_catalog(path, metadata.get("catalog_hash"), installed_hash(config.catalog_dir), config.strict_catalog, log)
    return HeadsSegmenter(NetworkHeads(network, device), network.config.width, network.config.height,
                          GroupingConfig(**metadata.get("grouping", {})))


def build_classical(config: SegmentationConfig, device: str) -> Segmenter:
    from services.segmentation.classical import ClassicalSegmenter

    return ClassicalSegmenter(config.classical)


def build_model(config: SegmentationConfig, device: str) -> Segmenter:
    """The user's exported model at ``model_input_size``, grouped with ``model_grouping``."""
    from services.segmentation.exported import load_heads
    from services.segmentation.learned import HeadsSegmenter

    width, height = config.model_input_size
    return HeadsSegmenter(load_heads(config.model_file, device, config.torch_threads), width, height,
                          config.model_grouping)


PRESETS: dict[str, Preset] = {
    "classical": Preset(rank=0, build=build_classical),
    "learned": Preset(rank=10, build=build_learned, available=lambda config: weights_path(config).is_file(),
                      why_not=lambda config: f"no weights file {weights_path(config)}"),
    "model": Preset(rank=20, build=build_model, available=lambda config: bool(config.model_file),
                    why_not=lambda config: "no model_file is configured"),
}
"""Preset name -> implementation."""


class UnknownPreset(LookupError):
    """No preset of that name, or it is not available here."""


def choose_preset(requested: str, config: SegmentationConfig, presets: dict[str, Preset] | None = None) -> str:
    """The preset serving a request naming ``requested`` ("" = the best available)."""
    presets = PRESETS if presets is None else presets
    if requested:
        preset = presets.get(requested)
        if preset is None:
            raise UnknownPreset(f"preset: no preset {requested!r}; known: {', '.join(sorted(presets))}")
        if not preset.available(config):
            raise UnknownPreset(f"preset: {requested!r} is not available here ({preset.why_not(config)})")
        return requested
    ready = [(preset.rank, name) for name, preset in presets.items() if preset.available(config)]
    if not ready:
        raise UnknownPreset("preset: none is available here")
    return max(ready)[1]
