"""Optional dense TSDF of the whole room, as a reconstruction-oriented scanner keeps (docs/architecture.md).

The paper's point (§6.3, Table 2) is that keeping partial object scans and a 2D grid costs far
less memory than a dense reconstruction. The ``coverage`` baseline (AsyncScan-style) integrates
every frame into a truncated signed distance field as well, so its memory compares as in the
paper. This uses Open3D's tensor ``VoxelBlockGrid`` (hash-mapped 16³ voxel blocks of 2 cm voxels
with TSDF, weight and colour), not the legacy ``ScalableTSDFVolume``, which is broken in Open3D
0.20. Open3D is imported only when this class is built, so fusion without dense mode stays lean.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from common.messages import RGBDFrame


@dataclass
class DenseConfig:
    """The dense TSDF (used when fusion runs in dense mode)."""

    voxel_m: float = 0.02
    """TSDF voxel side, metres."""
    block_resolution: int = 16
    """Voxels per block side."""
    initial_blocks: int = 512
    """Blocks allocated up front (the hash map grows beyond as needed)."""
    max_depth_m: float = 5.0
    """Depths beyond are not integrated, metres."""


_ATTRIBUTES = ("tsdf", "weight", "color")
_CHANNELS = (1, 1, 3)


class DenseTSDF:
    """A growing Open3D VoxelBlockGrid integrating every accepted frame."""

    def __init__(self, config: DenseConfig) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.config = config
        self._device = o3d.core.Device("CPU:0")
        self.grid = self._empty_grid()

    def _empty_grid(self) -> Any:
        o3c = self._o3d.core
        return self._o3d.t.geometry.VoxelBlockGrid(
            attr_names=_ATTRIBUTES, attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=_CHANNELS, voxel_size=self.config.voxel_m,
            block_resolution=self.config.block_resolution, block_count=self.config.initial_blocks,
            device=self._device)

    def integrate(self, frame: RGBDFrame) -> None:
        """Fuse one (already validated) frame."""
        o3c, geometry = self._o3d.core, self._o3d.t.geometry
        depth = geometry.Image(o3c.Tensor(np.ascontiguousarray(frame.depth)))
        color = geometry.Image(o3c.Tensor(np.ascontiguousarray(frame.color)))
        intrinsic = o3c.Tensor(np.asarray(frame.K, dtype=np.float64))
        extrinsic = o3c.Tensor(np.linalg.inv(np.asarray(frame.T_world_cam, dtype=np.float64)))
        depth_scale = 1.0 / frame.depth_scale
        blocks = self.grid.compute_unique_block_coordinates(depth, intrinsic, extrinsic, depth_scale,
                                                            self.config.max_depth_m)
        self.grid.integrate(blocks, depth, color, intrinsic, intrinsic, extrinsic, depth_scale,
                            self.config.max_depth_m)

    @property
    def active_blocks(self) -> int:
        return int(self.grid.hashmap().size())

    @property
    def block_bytes(self) -> int:
        """Bytes of one voxel block: float32 TSDF, weight and colour per voxel, and its int32 key."""
        return self.config.block_resolution ** 3 * 4 * sum(_CHANNELS) + 3 * 4

    @property
    def nbytes(self) -> int:
        """Bytes the voxel blocks hold: every allocated block (the hash map's capacity)."""
        return int(self.grid.hashmap().capacity()) * self.block_bytes

    def to_state(self) -> dict[str, Any]:
        hashmap = self.grid.hashmap()
        active = hashmap.active_buf_indices().numpy()
        keys = hashmap.key_tensor().numpy()[active]
        values = [tensor.numpy()[active] for tensor in hashmap.value_tensors()]
        order = np.lexsort(keys.T[::-1])
        return {"keys": keys[order], **{name: value[order] for name, value in zip(_ATTRIBUTES, values, strict=True)}}

    def load_state(self, state: dict[str, Any]) -> None:
        o3c = self._o3d.core
        self.grid = self._empty_grid()
        if len(state["keys"]):
            self.grid.hashmap().insert(o3c.Tensor(np.ascontiguousarray(state["keys"])),
                                       [o3c.Tensor(np.ascontiguousarray(state[name])) for name in _ATTRIBUTES])
