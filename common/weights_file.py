"""Weights files of the learned networks: a tagged, versioned ``torch.save`` dict.

The RGCN (paper §4.3) and the retrieval networks (§4.4) ship their weights inside the package as
``{"format": ..., "version": ..., "network": the network config's JSON, "state_dict": ...,
"metadata": {...}}``, loadable with ``torch.load(weights_only=True)``. Files are written
atomically (a temporary file, then a rename) and readable by anyone, and a file is loaded only
under the format and version its reader expects.

Weights also record the hash of the catalog they were trained on (``common.catalog``: it covers
the meshes); :func:`check_catalog` is how every service that loads weights compares it with its
catalog's, warning with both hashes, or refusing when configured strict.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch


class CatalogMismatch(ValueError):
    """Weights trained on another catalog than the one here, refused under ``strict_catalog``."""


def check_catalog(weights: Path | str, trained_on: str | None, catalog_hash: str | None, strict: bool,
                  logger: logging.Logger) -> None:
    """Compare the catalog hash ``weights`` record (``trained_on``) with the catalog's here.

    A difference logs a warning naming both hashes, or raises CatalogMismatch when ``strict``.
    ``catalog_hash`` None (no catalog index to read) cannot be checked: strict refuses, otherwise
    it is logged at info level.
    """
    from common.logs import event

    if catalog_hash is None:
        message = f"{weights}: trained on catalog {trained_on}; no catalog here to check it against"
        if strict:
            raise CatalogMismatch(f"{message} (strict_catalog)")
        event(logger, logging.INFO, message, weights=str(weights), trained_on=trained_on)
        return
    if trained_on == catalog_hash:
        return
    message = f"{weights}: trained on catalog {trained_on}, but the catalog here is {catalog_hash}"
    if strict:
        raise CatalogMismatch(f"{message}; refusing them (strict_catalog)")
    event(logger, logging.WARNING, f"{message}; their figures do not hold for it", weights=str(weights),
          trained_on=trained_on, catalog=catalog_hash)


def save_network(path: Path | str, file_format: str, version: int, network: torch.nn.Module,
                 metadata: dict[str, Any]) -> None:
    """Write ``network`` (which has a ``config.to_json()``) and ``metadata`` to ``path`` atomically."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": file_format, "version": version, "network": network.config.to_json(),
               "state_dict": network.state_dict(), "metadata": metadata}
    handle, temporary = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(handle)
    try:
        torch.save(payload, temporary)
        os.chmod(temporary, 0o644)  # mkstemp makes it private; shipped weights are read by anyone
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def load_network(path: Path | str, file_format: str, version: int, build: Callable[[dict[str, Any]], torch.nn.Module],
                 device: str = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """The network (eval mode, on ``device``) and metadata of a weights file; ``build(config JSON)`` makes the network.

    Raises ``ValueError`` unless the file is ``file_format`` weights of ``version``.
    """
    import torch

    payload = torch.load(Path(path), map_location=device, weights_only=True)
    if payload.get("format") != file_format or payload.get("version") != version:
        raise ValueError(f"{path}: not {file_format} v{version} weights")
    network = build(payload["network"])
    network.load_state_dict(payload["state_dict"])
    return network.to(device).eval(), dict(payload["metadata"])
