"""``recompose dataset build pose|scene|segmentation``: the dataset kinds by name and the build with a progress bar.

Each kind pairs its config dataclass with its shard maker; the manifest records the config (as a
dict), the split, the seed, the shard size and the catalog hash, so a resumed build provably
continues the same dataset (:mod:`sim.datasets.shards`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import Progress

from common.catalog import CATEGORIES, SYMMETRIES
from common.progress import progress_columns
from sim.datasets.pose import PoseDatasetConfig, make_pose_shard
from sim.datasets.scene import SceneDatasetConfig, make_scene_shard
from sim.datasets.segmentation import SegmentationDatasetConfig, make_segmentation_shard
from sim.datasets.shards import build_sharded


@dataclass(frozen=True)
class DatasetKind:
    """One kind of dataset: its config and how a shard is made."""

    config: Callable[[], Any]
    """Builds the default config dataclass."""
    shard_maker: Callable[..., Callable[..., dict]]
    """``shard_maker(catalog, split, config) -> make(index, size, rng, advance)``."""
    default_shard_size: int
    """Samples per shard by default."""


KINDS: dict[str, DatasetKind] = {
    "pose": DatasetKind(PoseDatasetConfig, make_pose_shard, 256),
    "scene": DatasetKind(SceneDatasetConfig, make_scene_shard, 64),
    "segmentation": DatasetKind(SegmentationDatasetConfig, make_segmentation_shard, 256),
}
"""Dataset kind -> definition."""


def build_dataset(kind: str, out: Path | str, n: int, *, catalog, seed: int = 0, split: str = "train",
                  shard_size: int | None = None, config: Any = None, progress: bool = True) -> dict[str, Any]:
    """Build or resume dataset ``kind`` of ``n`` samples into ``out``; returns the manifest.

    ``catalog`` is a :class:`common.catalog.Catalog`; ``config`` defaults to the kind's default.
    """
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {sorted(KINDS)}, got {kind!r}")
    if split not in ("train", "test"):
        raise ValueError(f"split: expected 'train' or 'test', got {split!r}")
    definition = KINDS[kind]
    config = config if config is not None else definition.config()
    parameters = {"seed": int(seed), "split": split, "shard_size": int(shard_size or definition.default_shard_size),
                  "catalog_hash": catalog.hash, "config": dataclasses.asdict(config)}
    tables = {"categories": list(CATEGORIES), "symmetries": list(SYMMETRIES)}
    make = definition.shard_maker(catalog, split, config)
    with Progress(*progress_columns(f"dataset {kind} ({split})"), console=Console(stderr=True), disable=not progress) as bar:
        task = bar.add_task("", total=n)
        return build_sharded(out, kind, n, parameters, tables, make,
                             on_progress=lambda done, total: bar.update(task, completed=done, total=total))
