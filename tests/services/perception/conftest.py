"""Fixtures for the perception tests: a tiny pose-network configuration, synthetic box scans, a square room."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from common.geometry import yaw_matrix
from services.perception.pose.input import PoseInputConfig
from services.perception.pose.net import PoseNetConfig
from services.perception.rgcn.scene_graph import Room, room_from_layout

BoxScan = Callable[..., tuple[np.ndarray, np.ndarray]]
SquareRoom = Callable[..., Room]

_FACES = {"-x": (0, -1), "+x": (0, 1), "-y": (1, -1), "+y": (1, 1), "-z": (2, -1), "+z": (2, 1)}


@pytest.fixture
def tiny_pose_configs() -> tuple[PoseNetConfig, PoseInputConfig]:
    """A pose network small enough to train a few steps in a unit test, and its input config."""
    net = PoseNetConfig(n_points=128, rotation_points=64, n_tokens=32, group_size=8, token_dim=16, n_blocks=1,
                        n_coarse_tokens=8, coarse_dim=32, attention_neighbours=4, feature_dim=32, completion_grid=6,
                        fold_width=32)
    return net, PoseInputConfig(n_points=128, n_tokens=32, n_coarse=8)


@pytest.fixture
def box_scan() -> BoxScan:
    """(partial points (N, 3), complete points (M, 3)) of a box standing on the floor z = 0.

    ``box_scan(extents, yaw, xy, faces=("-y", "+x", "+z"), n=600, m=600, seed=0)``: the partial
    scan samples only the named faces (object frame), the complete one every face.
    """

    def scan(extents, yaw: float, xy, faces=("-y", "+x", "+z"), n: int = 600, m: int = 600, seed: int = 0):
        rng = np.random.default_rng(seed)
        extents = np.asarray(extents, dtype=np.float64)
        centre = np.array([xy[0], xy[1], extents[2] / 2])

        def sample(names, count):
            local = rng.uniform(-0.5, 0.5, (count, 3)) * extents
            axes = rng.integers(len(names), size=count)
            for index, name in enumerate(names):
                axis, sign = _FACES[name]
                local[axes == index, axis] = sign * extents[axis] / 2
            return local @ yaw_matrix(yaw).T + centre

        return sample(faces, n), sample(tuple(_FACES), m)

    return scan


@pytest.fixture(scope="session")
def square_room() -> SquareRoom:
    """A :class:`Room` of boxes in a 4 m square room with 2.5 m walls and the floor at z = 0.

    ``square_room(centres (N, 3), extents (N, 3), features (N, F), category (N,), yaws=None, corner=(0, 0))``:
    box centres and extents in metres, world frame; yaws (N,) radians (None: all 0); ``corner``
    (2,) is the room's south-west corner, metres.
    """

    def room(centres, extents, features, category, yaws=None, corner=(0.0, 0.0)) -> Room:
        floor = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float) + corner
        rotation = yaw_matrix(np.zeros(len(centres)) if yaws is None else np.asarray(yaws, float))
        return room_from_layout(np.asarray(centres, float), rotation, np.asarray(extents, float), features, category,
                                floor, np.roll(floor, -1, 0), np.full(4, 2.5), floor, 0.0)

    return room
