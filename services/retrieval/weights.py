"""Retrieval weights on disk: the shipped file, its hash, saving and loading.

A weights file is a ``torch.save`` dict ``{"format": "recompose-retrieval", "version": 1,
"network": NetworkConfig JSON, "state_dict": ..., "metadata": {...}}``; metadata records the
catalog hash the networks were trained with, the data, the steps and the held-out figures.
The shipped file lives in the package (``services/retrieval/weights/retrieval.pt``, next to its
model card), so an installed package retrieves without training.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common.weights_file import load_network, save_network

if TYPE_CHECKING:
    from services.retrieval.networks import RetrievalNetwork

WEIGHTS_FORMAT = "recompose-retrieval"
WEIGHTS_VERSION = 1
SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights" / "retrieval.pt"
"""The weights shipped inside the package."""


def weights_hash(path: Path) -> str:
    """First 16 hex digits of the SHA-256 of the weights file."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def save_weights(path: Path, network: RetrievalNetwork, metadata: dict[str, Any]) -> None:
    """Write ``network`` and ``metadata`` to ``path`` (through a temporary file)."""
    save_network(path, WEIGHTS_FORMAT, WEIGHTS_VERSION, network, metadata)


def load_weights(path: Path, device: str = "cpu") -> tuple[RetrievalNetwork, dict[str, Any]]:
    """The network (in eval mode, on ``device``) and metadata of a weights file."""
    from services.retrieval.networks import NetworkConfig, RetrievalNetwork

    return load_network(path, WEIGHTS_FORMAT, WEIGHTS_VERSION,
                        lambda config: RetrievalNetwork(NetworkConfig.from_json(config)), device)
