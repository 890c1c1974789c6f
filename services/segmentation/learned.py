"""Serving the segmentation network: RGB-D frames -> instances (issue 14).

A frame of any size is resized to the network's input (nearest neighbour for colour and depth
alike, as the training frames were rendered by point sampling at that size, and no depth is
blended across an object's edge), run through the network (:meth:`SegmentationNet.predict`),
grouped into instances (:mod:`services.segmentation.grouping`), and the label image resized back
to the frame's size (nearest). Frames of one request go through the network as one batch.

Weights files (``services/segmentation/weights/segmentation.pt``) are
:mod:`common.weights_file` dicts: the network config, the state dict and metadata holding the
catalog hash trained on, the grouping config and the training record (MODEL_CARD.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import torch

from common.rpc_messages import SegmentFrame
from common.weights_file import load_network, save_network
from services.segmentation.grouping import GroupingConfig, group_batch
from services.segmentation.instances import Instances
from services.segmentation.net import SegmentationNet, SegmentationNetConfig, network_input

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHIPPED_WEIGHTS = WEIGHTS_DIR / "segmentation.pt"
"""Weights of the "learned" preset."""
WEIGHTS_FORMAT = "recompose-segmentation-weights"
WEIGHTS_VERSION = 1


def save_weights(path: Path, network: SegmentationNet, grouping: GroupingConfig, catalog_hash: str,
                 record: dict[str, Any]) -> None:
    """Write a weights file atomically."""
    save_network(path, WEIGHTS_FORMAT, WEIGHTS_VERSION, network,
                 {"catalog_hash": catalog_hash, "grouping": asdict(grouping), "record": record})


def load_weights(path: Path | str, device: str = "cpu") -> tuple[SegmentationNet, dict[str, Any]]:
    """The network (eval mode) and metadata of a weights file (ValueError if it is not one)."""
    return load_network(path, WEIGHTS_FORMAT, WEIGHTS_VERSION,
                        lambda text: SegmentationNet(SegmentationNetConfig.from_json(text)), device)


def frame_input(frame: SegmentFrame, width: int, height: int) -> np.ndarray:
    """The (4, height, width) network input of a frame of any size."""
    color, depth = np.asarray(frame.color), np.asarray(frame.depth)
    if color.shape[:2] != (height, width):
        color = cv2.resize(color, (width, height), interpolation=cv2.INTER_NEAREST)
        depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    return network_input(color, depth.astype(np.float32) * np.float32(frame.depth_scale))


def resize_instances(instances: Instances, height: int, width: int) -> Instances:
    """The same instances with the label image resized (nearest) to height x width."""
    if instances.mask.shape == (height, width):
        return instances
    mask = cv2.resize(instances.mask, (width, height), interpolation=cv2.INTER_NEAREST)
    return Instances(mask=mask, category_scores=instances.category_scores, scores=instances.scores)


class Heads(Protocol):
    """Anything giving the network's upsampled heads for a batch of inputs: the network itself,
    or a user's exported model (:mod:`services.segmentation.exported`)."""

    def __call__(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(semantic logits (B, C, H, W), centre heat (B, 1, H, W), offsets (B, 2, H, W)) of (B, 4, H, W)."""


class NetworkHeads:
    """The torch network's :meth:`SegmentationNet.predict`, without gradients, on its device."""

    def __init__(self, network: SegmentationNet, device: str):
        self.network, self.device = network.to(device).eval(), device

    @torch.no_grad()
    def __call__(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        outputs = self.network.predict(torch.from_numpy(inputs).to(self.device))
        return tuple(output.cpu().numpy() for output in outputs)


class HeadsSegmenter:
    """Frames -> instances through a heads model at a fixed input size."""

    def __init__(self, heads: Heads, width: int, height: int, grouping: GroupingConfig):
        self.heads, self.width, self.height, self.grouping = heads, width, height, grouping

    @classmethod
    def from_weights(cls, path: Path | str, device: str = "cpu") -> HeadsSegmenter:
        network, metadata = load_weights(path, device)
        return cls(NetworkHeads(network, device), network.config.width, network.config.height,
                   GroupingConfig(**metadata.get("grouping", {})))

    def segment(self, frame: SegmentFrame) -> Instances:
        return self.segment_many([frame])[0]

    def segment_many(self, frames: Sequence[SegmentFrame]) -> list[Instances]:
        """Each frame's instances, at its own size; one batch through the network."""
        if not frames:
            return []
        inputs = np.stack([frame_input(frame, self.width, self.height) for frame in frames])
        grouped = group_batch(*self.heads(inputs), self.grouping)
        return [resize_instances(instances, *np.asarray(frame.depth).shape)
                for frame, instances in zip(frames, grouped, strict=True)]
