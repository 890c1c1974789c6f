"""The torch device an expert worker runs on, shared by every worker that loads a network."""

from __future__ import annotations


def resolve_device(wanted: str, threads: int) -> str:
    """The torch device for ``wanted`` ("auto" = CUDA when present, else "cpu"; or "cpu", "cuda",
    "cuda:N"); gives torch ``threads`` CPU threads (at least one). Imports torch."""
    import torch

    torch.set_num_threads(max(1, threads))
    return ("cuda" if torch.cuda.is_available() else "cpu") if wanted == "auto" else wanted
