"""Where recompose keeps what it builds and remembers: one cache root, resolved in one place.

Everything lives under ``$RECOMPOSE_CACHE`` (default ``~/.cache/recompose``): the CAD catalog
(``catalog/``, or ``$RECOMPOSE_CATALOG``), generated datasets (``datasets/``, or
``$RECOMPOSE_DATA``), training runs (``train/``) and the services' checkpoints (``state/``).
A configured directory always wins over these defaults.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """``$RECOMPOSE_CACHE``, else ``~/.cache/recompose``."""
    configured = os.environ.get("RECOMPOSE_CACHE")
    return Path(configured).expanduser() if configured else Path.home() / ".cache" / "recompose"


def _override(variable: str, default: Path) -> Path:
    """``$variable`` when set, else ``default``."""
    configured = os.environ.get(variable)
    return Path(configured).expanduser() if configured else default


def catalog_dir() -> Path:
    """The CAD catalog: ``$RECOMPOSE_CATALOG``, else ``<cache>/catalog``."""
    return _override("RECOMPOSE_CATALOG", cache_root() / "catalog")


def datasets_dir() -> Path:
    """Generated training and held-out datasets: ``$RECOMPOSE_DATA``, else ``<cache>/datasets``."""
    return _override("RECOMPOSE_DATA", cache_root() / "datasets")


def train_dir(network: str) -> Path:
    """One network's training runs, a directory each (``recompose train``): ``<cache>/train/<network>``."""
    return cache_root() / "train" / network


def state_dir(configured: str | os.PathLike | None = None) -> Path:
    """The services' per-robot checkpoints: ``configured`` when given, else ``<cache>/state``."""
    return Path(configured).expanduser() if configured else cache_root() / "state"
