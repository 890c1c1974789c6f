"""The segmentation network: a light RGB-D encoder-decoder with Panoptic-DeepLab's heads.

Design after Panoptic-DeepLab (Cheng et al., "Panoptic-DeepLab: A Simple, Strong, and Fast
Baseline for Bottom-Up Panoptic Segmentation", CVPR 2020): a per-pixel semantic head (background
plus one class per catalog category) and a class-agnostic instance head predicting, per pixel,
a centre heatmap and the offset from the pixel to its instance's centre. Instances are then
grouped without proposals (:mod:`services.segmentation.grouping`): peaks of the heatmap are the
centres and every foreground pixel joins the centre its offset points nearest to. That suits a
2-core machine: one forward pass, no RoI stage, no anchors, trainable from scratch.

The encoder is a small residual CNN (four stride-2 stages, BatchNorm, ReLU) over four input
channels (RGB and depth, :func:`network_input`), with an image-pooling context branch at 1/16
resolution (as in DeepLab's ASPP) so large objects see the whole frame; a U-Net style decoder
fuses the skips back to 1/2 resolution, where both heads run (and training's losses); for
inference their outputs are upsampled bilinearly to the input size. At 160x120 its convolutions
cost 0.21 GMAC per frame.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from common.catalog import CATEGORIES

DEPTH_NORMALISER_M = 4.0
"""Depth enters the network as metres / this (0 where invalid)."""
OFFSET_SCALE_PX = 10.0
"""The offset head's raw output times this is the offset in pixels of its (half) resolution."""


@dataclass(frozen=True)
class SegmentationNetConfig:
    """The network's shape and input size."""

    width: int = 160
    """Input width, pixels (frames are resized to it)."""
    height: int = 120
    """Input height, pixels."""
    channels: tuple[int, ...] = (16, 32, 64, 96)
    """Channels of the four encoder stages (1/2, 1/4, 1/8, 1/16 resolution)."""
    decoder_channels: tuple[int, ...] = (48, 32, 24)
    """Channels of the decoder at 1/8, 1/4 and 1/2 resolution."""
    n_classes: int = len(CATEGORIES) + 1
    """Semantic classes: 0 = background (floor, walls, nothing), then CATEGORIES in order."""

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> SegmentationNetConfig:
        values = json.loads(text)
        return cls(**{key: tuple(value) if isinstance(value, list) else value for key, value in values.items()})


def conv_bn(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    """3x3 convolution, BatchNorm, ReLU."""
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False),
                         nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True))


class ResidualStage(nn.Module):
    """A stride-2 convolution, then a residual pair of 3x3 convolutions."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.down = conv_bn(in_channels, out_channels, stride=2)
        self.body = nn.Sequential(conv_bn(out_channels, out_channels),
                                  nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False),
                                  nn.BatchNorm2d(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.down(x)
        return F.relu(x + self.body(x))


class SegmentationNet(nn.Module):
    """RGB-D (B, 4, H, W) -> semantic logits (B, C, h, w), centre heat (B, 1, h, w) and offsets
    (B, 2, h, w) (dx, dy from the pixel to its instance's centre, in pixels of h x w), at
    h, w = H / 2, W / 2 (:meth:`predict` gives them at H x W)."""

    def __init__(self, config: SegmentationNetConfig | None = None):
        super().__init__()
        self.config = config = config or SegmentationNetConfig()
        widths = (4, *config.channels)
        self.stages = nn.ModuleList(ResidualStage(widths[i], widths[i + 1]) for i in range(len(config.channels)))
        deepest = config.channels[-1]
        self.context = nn.Sequential(nn.Conv2d(deepest, deepest, 1, bias=False), nn.ReLU(inplace=True))
        skips = config.channels[-2::-1]
        ins = [deepest * 2, *config.decoder_channels[:-1]]
        self.decoder = nn.ModuleList(conv_bn(ins[i] + skips[i], config.decoder_channels[i])
                                     for i in range(len(config.decoder_channels)))
        last = config.decoder_channels[-1]
        self.semantic_head = nn.Conv2d(last, config.n_classes, 1)
        self.instance_head = nn.Conv2d(last, 3, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The heads at half the input resolution (training computes its losses there)."""
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        pooled = self.context(x.mean(dim=(2, 3), keepdim=True)).expand_as(x)
        x = torch.cat([x, pooled], dim=1)
        for block, skip in zip(self.decoder, features[-2::-1], strict=False):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        instance = self.instance_head(x)
        return self.semantic_head(x), instance[:, :1], instance[:, 1:] * OFFSET_SCALE_PX

    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The heads upsampled (bilinearly) to the input resolution, offsets in input pixels."""
        semantic, centre, offsets = self(x)
        size = x.shape[-2:]
        scale = size[-1] / semantic.shape[-1]
        return (F.interpolate(semantic, size=size, mode="bilinear", align_corners=False),
                F.interpolate(centre, size=size, mode="bilinear", align_corners=False),
                F.interpolate(offsets, size=size, mode="bilinear", align_corners=False) * scale)


def network_input(color: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """The network's (4, H, W) float32 input of one frame at its size: RGB in [-0.5, 0.5] and
    depth / DEPTH_NORMALISER_M (0 where invalid)."""
    rgb = np.asarray(color, dtype=np.float32).transpose(2, 0, 1) / 255.0 - 0.5
    depth = np.asarray(depth_m, dtype=np.float32)[None] / DEPTH_NORMALISER_M
    return np.concatenate([rgb, depth], axis=0)
