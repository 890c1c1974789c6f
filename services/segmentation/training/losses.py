"""Panoptic-DeepLab's training loss (Cheng et al. 2020): semantic cross-entropy, centre MSE, offset L1."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from services.segmentation.net import OFFSET_SCALE_PX


@dataclass(frozen=True)
class SegmentationLossConfig:
    """Weights of the three terms."""

    semantic_weight: float = 1.0
    """Per-pixel cross-entropy over background + categories."""
    hard_pixel_fraction: float = 0.3
    """Share of the hardest pixels (highest cross-entropy) the semantic term averages over (1 = all)."""
    centre_weight: float = 200.0
    """Mean squared error of the centre heatmap (Panoptic-DeepLab's 200)."""
    offset_weight: float = 1.0
    """L1 of the offsets over instance pixels, in units of OFFSET_SCALE_PX."""


@dataclass
class LossTerms:
    total: torch.Tensor
    semantic: torch.Tensor
    centre: torch.Tensor
    offset: torch.Tensor


def segmentation_loss(outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor], semantic: torch.Tensor,
                      heat: torch.Tensor, offsets: torch.Tensor, weight: torch.Tensor,
                      config: SegmentationLossConfig) -> LossTerms:
    """The weighted sum of the terms for the network's half-resolution outputs and the targets."""
    logits, centre, predicted_offsets = outputs
    pixel_ce = F.cross_entropy(logits, semantic, reduction="none").flatten()
    hardest = max(1, int(config.hard_pixel_fraction * pixel_ce.numel()))
    semantic_term = torch.topk(pixel_ce, hardest, sorted=False).values.mean()
    centre_term = F.mse_loss(centre, heat)
    offset_term = ((predicted_offsets - offsets).abs() * weight).sum() / (weight.sum() * 2).clamp_min(1.0) / OFFSET_SCALE_PX
    total = (config.semantic_weight * semantic_term + config.centre_weight * centre_term
             + config.offset_weight * offset_term)
    return LossTerms(total=total, semantic=semantic_term, centre=centre_term, offset=offset_term)
