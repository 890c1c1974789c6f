"""Fixtures for the retrieval tests: the tiny catalog's model bank, raycast scans, a small trained network.

Scans are made here, not by the pose dataset builder (rooms, segmentation), so that each test
controls exactly what is seen: one catalog mesh placed by (rotation, scale, translation), seen
from a camera ``distance`` away at ``azimuth`` and ``elevation`` (radians), Open3D raycasting.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import open3d as o3d
import pytest

from common.geometry import yaw_matrix, yaw_to_quat
from common.obb import OBB
from services.retrieval.retriever import ScanQuery

Scanner = Callable[..., np.ndarray]


def raycast_scan(mesh, rotation: np.ndarray, scale: np.ndarray, translation: np.ndarray, azimuth: float,
                 elevation: float = 0.5, distance: float = 2.5, pixels: int = 96, noise_m: float = 0.0,
                 rng: np.random.Generator | None = None) -> np.ndarray:
    """World points (N, 3) a pinhole camera aimed at ``translation`` sees of the placed mesh."""
    vertices = (np.asarray(mesh.vertices) * scale) @ np.asarray(rotation).T + translation
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces).astype(np.uint32)))
    eye = translation + distance * np.array([np.cos(azimuth) * np.cos(elevation),
                                             np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
    rays = scene.create_rays_pinhole(fov_deg=60.0, center=translation.astype(np.float32).tolist(),
                                     eye=eye.astype(np.float32).tolist(), up=[0.0, 0.0, 1.0],
                                     width_px=pixels, height_px=pixels)
    hits = scene.cast_rays(rays)["t_hit"].numpy().reshape(-1)
    origins_directions = rays.numpy().reshape(-1, 6)
    seen = np.isfinite(hits)
    points = origins_directions[seen, :3] + origins_directions[seen, 3:] * hits[seen, None]
    if noise_m > 0:
        points = points + (rng or np.random.default_rng(0)).normal(0.0, noise_m, points.shape)
    return points.astype(np.float64)


def complete_scan_queries(catalog, seed: int, prior: bool) -> list[tuple]:
    """A complete, placed scan of every model (scaled by up to 3 %: two variants of a family can
    differ by little more than their size) with a box whose axes are relabelled by a random
    quarter turn (front unknown): (query, model, GT rotation, GT world samples)."""
    rng = np.random.default_rng(seed)
    queries = []
    for model in catalog.models:
        yaw, scale = rng.uniform(-np.pi, np.pi), rng.uniform(0.97, 1.03, 3)
        rotation, centre = yaw_matrix(yaw), np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 1.0])
        world = (catalog.surface_points(model.id, 3000, seed=7) * scale) @ rotation.T + centre
        turn = int(rng.integers(4))
        extents = np.asarray(model.extents) * scale
        box = OBB.from_yaw(centre, yaw + turn * np.pi / 2, extents[[1, 0, 2]] if turn % 2 else extents)
        votes = {model.category: 1.0} if prior else {}
        gt = (catalog.surface_points(model.id, 2000, seed=1) * scale) @ rotation.T + centre
        queries.append((ScanQuery(world, box, votes), model, rotation, gt))
    return queries


@pytest.fixture(scope="session")
def complete_scans_of() -> Callable[..., list[tuple]]:
    """:func:`complete_scan_queries` itself, for another catalog."""
    return complete_scan_queries


@pytest.fixture(scope="session")
def complete_scans(tiny_catalog) -> Callable[..., list[tuple]]:
    """:func:`complete_scan_queries` of the tiny catalog."""
    return lambda seed, prior: complete_scan_queries(tiny_catalog, seed, prior)


@pytest.fixture(scope="session")
def scanner() -> Scanner:
    """:func:`raycast_scan`, for tests that place and scan a model themselves."""
    return raycast_scan


@pytest.fixture(scope="session")
def tiny_bank(tiny_catalog, tmp_path_factory):
    from services.retrieval.model_bank import ModelBank

    return ModelBank.load_or_compute(tiny_catalog, tmp_path_factory.mktemp("retrieval_cache"))


@pytest.fixture(scope="session")
def scan_arrays(tiny_catalog) -> Callable[[str, int, int], dict[str, np.ndarray]]:
    """Pose-shard-like arrays (sim.datasets.pose fields retrieval reads) of raycast scans of one split."""

    def make(split: str, per_model: int, seed: int) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(seed)
        rows = {name: [] for name in ("points", "n_points", "obb_center", "obb_rotation", "obb_extents", "cad_id",
                                      "room_seed")}
        width = 1024
        for number, info in enumerate(m for m in tiny_catalog.models if m.split == split):
            for sample in range(per_model):
                yaw, scale = rng.uniform(-np.pi, np.pi), rng.uniform(0.9, 1.1, 3)
                extents = np.asarray(info.extents) * scale
                centre = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), extents[2] / 2])
                points = raycast_scan(tiny_catalog.mesh(info.id), yaw_matrix(yaw), scale, centre,
                                      azimuth=rng.uniform(-np.pi, np.pi), elevation=rng.uniform(0.2, 0.9),
                                      pixels=64, noise_m=0.003, rng=rng)
                points = points[rng.permutation(len(points))[:width]]
                padded = np.zeros((width, 3), np.float32)
                padded[:len(points)] = points
                for name, value in (("points", padded), ("n_points", len(points)), ("obb_center", centre),
                                    ("obb_rotation", yaw_to_quat(yaw)), ("obb_extents", extents),
                                    ("cad_id", info.id), ("room_seed", number * 100 + sample)):
                    rows[name].append(value)
        return {name: np.array(values) for name, values in rows.items()}

    return make


@pytest.fixture(scope="session")
def small_training(tiny_bank, scan_arrays, tmp_path_factory):
    """A small retrieval network trained for a few hundred steps on raycast scans of the tiny
    catalog's train-split models: (TrainResult, TrainConfig)."""
    from services.retrieval.networks import NetworkConfig
    from services.retrieval.training import TrainConfig, train
    from services.retrieval.training_data import ScanSet

    scans = ScanSet.from_arrays(scan_arrays("train", 10, 0), tiny_bank, 1024, np.random.default_rng(0))
    config = TrainConfig(network=NetworkConfig(points=128, point_widths=(32, 64), latent_dim=32, decoder_width=128),
                         steps=100, batch_size=32, contrast_models=32, eval_every=100, checkpoint_every=100,
                         warmup_steps=20, learning_rate=3e-3)
    return train(scans, tiny_bank, config, tmp_path_factory.mktemp("checkpoints")), config
