"""Instances from the network's heads: Panoptic-DeepLab's proposal-free grouping (Cheng et al. 2020).

Centres are the peaks of the centre heatmap (a pixel that is the maximum of its
``nms_kernel`` window and above ``centre_threshold``, at most ``max_instances`` of them);
foreground is where the semantic head gives background less than half; every foreground pixel
joins the centre nearest to where its offset points. An instance's category distribution is the
mean of the semantic head's object-class probabilities over its pixels (renormalised), its score
the centre's heat times the mean foreground probability of its pixels; instances smaller than
``min_pixels`` are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from services.segmentation.instances import Instances


@dataclass(frozen=True)
class GroupingConfig:
    """How heatmap peaks and offsets become instances."""

    centre_threshold: float = 0.1
    """Least heat of a centre."""
    nms_kernel: int = 7
    """Window (pixels, odd) a centre must be the maximum of."""
    max_instances: int = 48
    """Most centres kept (the hottest)."""
    min_pixels: int = 12
    """Fewest pixels of an instance at the network's input size."""


def group_instances(semantic_logits: torch.Tensor, centre: torch.Tensor, offsets: torch.Tensor,
                    config: GroupingConfig) -> Instances:
    """One frame's instances from (C, H, W) semantic logits, (1, H, W) heat and (2, H, W) offsets."""
    height, width = semantic_logits.shape[-2:]
    probabilities = torch.softmax(semantic_logits, dim=0)
    foreground = probabilities[0] < 0.5
    heat = centre[0]
    pooled = F.max_pool2d(heat[None, None], config.nms_kernel, stride=1, padding=config.nms_kernel // 2)[0, 0]
    peaks = torch.nonzero((heat == pooled) & (heat > config.centre_threshold))
    if peaks.numel() == 0 or not bool(foreground.any()):
        return Instances.empty(height, width)
    peak_heat = heat[peaks[:, 0], peaks[:, 1]]
    order = torch.argsort(peak_heat, descending=True)[:config.max_instances]
    peaks, peak_heat = peaks[order].float(), peak_heat[order]
    rows, cols = torch.nonzero(foreground, as_tuple=True)
    pointed = torch.stack([rows + offsets[1, rows, cols], cols + offsets[0, rows, cols]], dim=1)
    nearest = torch.cdist(pointed, peaks).argmin(dim=1)
    counts = torch.bincount(nearest, minlength=len(peaks))
    kept = torch.nonzero(counts >= config.min_pixels)[:, 0]
    if kept.numel() == 0:
        return Instances.empty(height, width)
    renumber = torch.zeros(len(peaks), dtype=torch.int64)
    renumber[kept] = torch.arange(1, len(kept) + 1)
    labels = renumber[nearest]
    mask = torch.zeros((height, width), dtype=torch.int64)
    mask[rows, cols] = labels
    pixel_probabilities = probabilities[:, rows, cols]
    sums = torch.zeros((len(kept) + 1, probabilities.shape[0])).index_add_(0, labels, pixel_probabilities.T)[1:]
    pixels = sums.sum(dim=1, keepdim=True).clamp_min(1e-9)
    objects = sums[:, 1:]
    category_scores = objects / objects.sum(dim=1, keepdim=True).clamp_min(1e-9)
    foreground_probability = objects.sum(dim=1) / pixels[:, 0]
    scores = peak_heat[kept].clamp(0.0, 1.0) * foreground_probability
    return Instances(mask=mask.numpy().astype(np.int32), category_scores=category_scores.numpy().astype(np.float32),
                     scores=scores.numpy().astype(np.float32))


def group_batch(semantic_logits: np.ndarray, centre: np.ndarray, offsets: np.ndarray,
                config: GroupingConfig) -> list[Instances]:
    """:func:`group_instances` of every frame of a batch of heads ((B, C, H, W), (B, 1, H, W), (B, 2, H, W))."""
    return [group_instances(torch.from_numpy(s), torch.from_numpy(c), torch.from_numpy(o), config)
            for s, c, o in zip(semantic_logits, centre, offsets, strict=True)]
