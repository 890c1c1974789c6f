"""Fixtures for the segmentation service tests: small synthetic RGB-D frames and a seeded random network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.geometry import camera_pose
from common.rpc_messages import SegmentFrame


def box_frame(width: int = 80, height: int = 60, seed: int = 0) -> SegmentFrame:
    """A frame of a wall 3 m ahead with a box 1.5 m ahead filling the middle third (:func:`box_region`),
    seen by a camera 1.3 m above the floor looking horizontally along +x."""
    rng = np.random.default_rng(seed)
    depth = np.full((height, width), 3000, np.uint16)
    depth[box_region(width, height)] = 1500
    color = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    K = np.array([[width * 0.8, 0, width / 2], [0, width * 0.8, height / 2], [0, 0, 1]], float)
    return SegmentFrame(K=K, T_world_cam=camera_pose(np.array([0.0, 0.0, 1.3]), yaw=0.0, pitch=0.0), color=color,
                        depth=depth, depth_scale=0.001)


def box_region(width: int, height: int) -> tuple[slice, slice]:
    """Rows and columns of :func:`box_frame`'s box."""
    return slice(height // 3, 2 * height // 3), slice(width // 3, 2 * width // 3)


@pytest.fixture(scope="session")
def random_weights(tmp_path_factory) -> Path:
    """A randomly initialised SegmentationNet (seed 0) at 80x60 input, saved as a weights file."""
    import torch

    from services.segmentation.grouping import GroupingConfig
    from services.segmentation.learned import save_weights
    from services.segmentation.net import SegmentationNet, SegmentationNetConfig

    torch.manual_seed(0)
    network = SegmentationNet(SegmentationNetConfig(width=80, height=60)).eval()
    with torch.no_grad():  # enough centre heat for a random network's peaks to become instances
        last = [module for module in network.instance_head.modules() if isinstance(module, torch.nn.Conv2d)][-1]
        last.bias[0] += 0.5
    path = tmp_path_factory.mktemp("segmentation") / "random.pt"
    save_weights(path, network, GroupingConfig(), catalog_hash="test", record={})
    return path
