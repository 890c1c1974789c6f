"""Segmentation frames in memory, and the batches and targets training draws from them.

Frames come from a segmentation dataset (:mod:`sim.datasets.segmentation`). Targets follow
Panoptic-DeepLab (Cheng et al. 2020) at the network's output resolution, half the input's: the
semantic class of every pixel (0 = background, else 1 + category index), a heatmap that is a
Gaussian of ``centre_sigma_px`` around each instance's centre of mass (the maximum where two
overlap), and every instance pixel's offset to its centre. Instances with fewer than
``min_instance_px`` output pixels keep their class but get no centre and no offset (they are too
small to be asked for). Augmentation: a horizontal flip (offsets' x negated), and a colour gain
per channel plus a brightness shift.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from services.segmentation.net import network_input


@dataclass(frozen=True)
class TargetConfig:
    """How instance images become training targets."""

    centre_sigma_px: float = 2.0
    """Standard deviation of the centre Gaussian, output pixels."""
    min_instance_px: int = 4
    """Fewest output pixels of an instance that gets a centre and offsets."""
    flip: bool = True
    """Flip half the frames horizontally."""
    color_gain: float = 0.15
    """Per-channel colour gains are uniform in 1 ± this."""
    brightness: float = 0.08
    """Brightness shifts are uniform in ± this (colour in [0, 1])."""


@dataclass
class Frames:
    """Rendered frames with their true instances (the shard arrays, concatenated)."""

    color: np.ndarray
    """(N, H, W, 3) uint8."""
    depth_m: np.ndarray
    """(N, H, W) float32 metres, 0 = invalid."""
    instance: np.ndarray
    """(N, H, W) uint8 instance numbers, 0 = background."""
    instance_category: np.ndarray
    """(N, MAX_INSTANCES) int8 category index of instance number i + 1, -1 = none."""

    def __len__(self) -> int:
        return len(self.color)

    def subset(self, indices: np.ndarray) -> Frames:
        return Frames(self.color[indices], self.depth_m[indices], self.instance[indices],
                      self.instance_category[indices])

    def semantic(self, index: int) -> np.ndarray:
        """(H, W) int64 class of frame ``index``: 0 = background, else 1 + category index."""
        lookup = np.concatenate([[0], self.instance_category[index].astype(np.int64) + 1])
        return lookup[self.instance[index]]


def load_frames(root: Path | str, limit: int | None = None) -> Frames:
    """The completed shards of the dataset at ``root`` (at most ``limit`` frames)."""
    from sim.datasets.shards import iter_shards

    parts: dict[str, list[np.ndarray]] = {"color": [], "depth": [], "instance": [], "instance_category": []}
    count = 0
    for shard in iter_shards(root):
        for name in parts:
            parts[name].append(shard[name])
        count += len(shard["color"])
        if limit is not None and count >= limit:
            break
    if not count:
        raise ValueError(f"{root}: no completed shards")
    arrays = {name: np.concatenate(values)[:limit] for name, values in parts.items()}
    return Frames(color=arrays["color"], depth_m=arrays["depth"].astype(np.float32) * np.float32(0.001),
                  instance=arrays["instance"], instance_category=arrays["instance_category"])


def targets(instance: np.ndarray, categories: np.ndarray, config: TargetConfig
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(semantic (h, w) int64, heat (h, w) float32, offsets (2, h, w) float32 dx, dy, offset
    weight (h, w) float32) at half the resolution of ``instance`` (H, W)."""
    small = instance[::2, ::2]
    height, width = small.shape
    lookup = np.concatenate([[0], categories.astype(np.int64) + 1])
    semantic = lookup[small]
    heat = np.zeros((height, width), np.float32)
    offsets = np.zeros((2, height, width), np.float32)
    weight = np.zeros((height, width), np.float32)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    for number in np.unique(small):
        if number == 0:
            continue
        inside = small == number
        if np.count_nonzero(inside) < config.min_instance_px:
            continue
        centre_row, centre_col = rows[inside].mean(), cols[inside].mean()
        gaussian = np.exp(-((rows - centre_row) ** 2 + (cols - centre_col) ** 2) / (2 * config.centre_sigma_px ** 2))
        np.maximum(heat, gaussian, out=heat)
        offsets[0][inside] = centre_col - cols[inside]
        offsets[1][inside] = centre_row - rows[inside]
        weight[inside] = 1.0
    return semantic, heat, offsets, weight


def batch(frames: Frames, indices: np.ndarray, config: TargetConfig, rng: np.random.Generator | None
          ) -> tuple[torch.Tensor, ...]:
    """(inputs (B, 4, H, W), semantic (B, h, w), heat (B, 1, h, w), offsets (B, 2, h, w),
    offset weight (B, 1, h, w)) of the frames at ``indices``, augmented when ``rng`` is given."""
    inputs, semantics, heats, offsets, weights = [], [], [], [], []
    for index in indices:
        color, depth, instance = frames.color[index], frames.depth_m[index], frames.instance[index]
        x = network_input(color, depth)
        semantic, heat, offset, weight = targets(instance, frames.instance_category[index], config)
        if rng is not None:
            if config.flip and rng.random() < 0.5:
                x, semantic, heat, weight = x[..., ::-1], semantic[..., ::-1], heat[..., ::-1], weight[..., ::-1]
                offset = offset[..., ::-1] * np.array([-1.0, 1.0], np.float32)[:, None, None]
            gain = rng.uniform(1 - config.color_gain, 1 + config.color_gain, 3).astype(np.float32)
            shift = np.float32(rng.uniform(-config.brightness, config.brightness))
            x = x.copy()
            x[:3] = (x[:3] + 0.5) * gain[:, None, None] + shift - 0.5
        inputs.append(np.ascontiguousarray(x))
        semantics.append(np.ascontiguousarray(semantic))
        heats.append(np.ascontiguousarray(heat))
        offsets.append(np.ascontiguousarray(offset))
        weights.append(np.ascontiguousarray(weight))
    return (torch.from_numpy(np.stack(inputs)), torch.from_numpy(np.stack(semantics)),
            torch.from_numpy(np.stack(heats))[:, None], torch.from_numpy(np.stack(offsets)),
            torch.from_numpy(np.stack(weights))[:, None])
