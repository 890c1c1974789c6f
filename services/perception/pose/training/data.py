"""Pose training samples: dataset shards -> normalised network inputs and targets (paper §4.2).

Reads the pose datasets of :mod:`sim.datasets.pose` (partial scans with the GT complete-shape
OBB, symmetry and complete surface sample, world frame) and prepares each sample once as the
network sees it (:func:`services.perception.pose.input.normalise_scan`): P0 in nested FPS
order, the GT box, rotation and complete sample in the same normalised frame, and Eq. 2's weight
of each complete point (its distance to P0 over the largest such distance; augmentation, a rigid
motion and a uniform scaling, leaves it unchanged). Training draws
batches with augmentation that keeps the ground truth exact: a random turn about +z (our rooms
align most objects with their walls, so headings would otherwise cluster at quarter turns) and
a mirror through the object's own y-z plane (a mirrored chair is a chair with the same box and
front). After augmentation each sample is re-normalised as inference would do, local frame
included.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from common.catalog import SYMMETRIES, symmetry_yaws
from common.geometry import quat_to_matrix, yaw_matrix
from services.perception.pose.input import PoseInputConfig, local_frame, normalise_scan
from services.perception.pose.training.losses import PoseTargets

MAX_SYMMETRY_YAWS = 4
"""Padded length of the per-sample symmetry yaw lists (c4 has the most discrete ones)."""

COMPLETE_POINTS = 1024
"""GT complete-shape points kept per sample for the chamfer loss."""

PREPARATION_VERSION = 3
"""Changes when prepared samples change, so cached preparations are redone."""


@dataclass
class PreparedPoses:
    """Samples prepared for the network, all arrays with the sample count S first."""

    points: np.ndarray
    """(S, n, 3) float32 P0, normalised, nested FPS order."""
    floor_height: np.ndarray
    """(S,) float32 floor height, normalised."""
    center: np.ndarray
    """(S, 3) float32 GT OBB centre, normalised."""
    object_rotation: np.ndarray
    """(S, 3, 3) float32 GT object rotation (box frame in the world)."""
    extents: np.ndarray
    """(S, 3) float32 GT OBB sides, normalised."""
    complete: np.ndarray
    """(S, COMPLETE_POINTS, 3) float32 GT complete surface sample, normalised."""
    complete_weight: np.ndarray
    """(S, COMPLETE_POINTS) float32 Eq. 2 weight of each complete point: d(q, P0) / max_q d(q, P0)."""
    symmetry: np.ndarray
    """(S,) int8 index into common.catalog.SYMMETRIES."""
    scan_centre: np.ndarray
    """(S, 3) float64 world point of each normalised origin, metres."""
    scan_frame: np.ndarray
    """(S, 3, 3) float64 rotation of each normalised frame's axes in the world."""
    scale: np.ndarray
    """(S,) float64 metres per normalised unit."""
    category: np.ndarray
    """(S,) int16 GT category index (common.catalog.CATEGORIES)."""

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, indices: np.ndarray) -> PreparedPoses:
        return PreparedPoses(**{name: getattr(self, name)[indices] for name in self.__dataclass_fields__})

    @classmethod
    def concatenate(cls, parts: list[PreparedPoses]) -> PreparedPoses:
        return cls(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in cls.__dataclass_fields__})

    def save(self, path: Path) -> None:
        partial = path.with_name(f".{path.name}.partial")
        with open(partial, "wb") as handle:
            np.savez(handle, **{name: getattr(self, name) for name in self.__dataclass_fields__})
        partial.replace(path)

    @classmethod
    def load(cls, path: Path) -> PreparedPoses:
        with np.load(path, allow_pickle=False) as data:
            return cls(**{name: data[name] for name in cls.__dataclass_fields__})


def prepare_shard(shard: dict[str, np.ndarray], symmetries: list[str], config: PoseInputConfig,
                  seed: int = 0) -> PreparedPoses:
    """The samples of one pose shard (``sim.datasets.pose`` arrays) prepared for the network.

    ``symmetries`` is the manifest's code table of the ``symmetry`` column.
    """
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {name: [] for name in PreparedPoses.__dataclass_fields__}
    for index in range(len(shard["n_points"])):
        scan = normalise_scan(shard["points"][index, :shard["n_points"][index]], float(shard["floor_z"][index]), config)
        complete = shard["complete"][index]
        complete = complete[rng.choice(len(complete), COMPLETE_POINTS, replace=len(complete) < COMPLETE_POINTS)]
        rows["points"].append(scan.points)
        rows["floor_height"].append(scan.floor_height)
        rows["center"].append(((shard["obb_center"][index] - scan.centre) @ scan.frame) / scan.scale)
        rows["object_rotation"].append(scan.frame.T @ quat_to_matrix(shard["obb_rotation"][index]))
        rows["extents"].append(shard["obb_extents"][index] / scan.scale)
        rows["complete"].append(((complete - scan.centre) @ scan.frame) / scan.scale)
        to_input, _ = cKDTree(scan.points).query(rows["complete"][-1])
        rows["complete_weight"].append(to_input / max(float(to_input.max()), 1e-9))
        rows["symmetry"].append(SYMMETRIES.index(symmetries[int(shard["symmetry"][index])]))
        rows["scan_centre"].append(scan.centre)
        rows["scan_frame"].append(scan.frame)
        rows["scale"].append(scan.scale)
        rows["category"].append(shard["category"][index])
    dtypes = {"symmetry": np.int8, "scan_centre": np.float64, "scan_frame": np.float64, "scale": np.float64,
              "category": np.int16}
    return PreparedPoses(**{name: np.asarray(values, dtype=dtypes.get(name, np.float32)) for name, values in rows.items()})


def load_prepared(data_dir: Path, config: PoseInputConfig, cache_dir: Path, progress=None) -> PreparedPoses:
    """Every completed shard of the pose dataset at ``data_dir``, prepared (cached per shard).

    The cache key holds the input config, the dataset parameters and the shard file's size and
    time, so a changed dataset or config is prepared afresh. ``progress(done, total)`` is called per shard.
    """
    from sim.datasets.shards import completed_shards, load_shard, read_manifest

    manifest = read_manifest(data_dir)
    if manifest["kind"] != "pose":
        raise ValueError(f"{data_dir}: expected a pose dataset, got {manifest['kind']!r}")
    key = json.dumps({"input": config.__dict__, "dataset": manifest["parameters"], "complete": COMPLETE_POINTS,
                      "version": PREPARATION_VERSION},
                     sort_keys=True)
    cache_dir.mkdir(parents=True, exist_ok=True)
    shards = completed_shards(data_dir)
    if not shards:
        raise ValueError(f"{data_dir}: no completed shards yet")
    parts = []
    for done, shard_path in enumerate(shards):
        stat = shard_path.stat()
        cached = cache_dir / f"{shard_path.stem}-{_digest(f'{key} {shard_path.name} {stat.st_size} {stat.st_mtime_ns}')}.npz"
        if not cached.is_file():
            prepare_shard(load_shard(shard_path), manifest["symmetries"], config).save(cached)
        parts.append(PreparedPoses.load(cached))
        if progress:
            progress(done + 1, len(shards))
    return PreparedPoses.concatenate(parts)


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def symmetry_table(symmetry: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Padded symmetry yaws (S, MAX_SYMMETRY_YAWS) and the continuous flags (S,) of symmetry codes."""
    yaws = np.zeros((len(symmetry), MAX_SYMMETRY_YAWS))
    for code, name in enumerate(SYMMETRIES):
        if name != "inf":
            own = symmetry_yaws(name)
            yaws[symmetry == code] = np.resize(own, MAX_SYMMETRY_YAWS)
    return yaws, symmetry == SYMMETRIES.index("inf")


def augment(batch: PreparedPoses, rng: np.random.Generator, align_to_footprint: bool = True) -> PreparedPoses:
    """A copy of ``batch`` turned by random yaws, half of it mirrored, then re-normalised.

    Re-normalising is what inference does (:func:`services.perception.pose.input.local_frame`,
    with the footprint alignment of ``align_to_footprint``), so the augmented inputs are inputs
    the network can meet.
    """
    count = len(batch)
    turn = yaw_matrix(rng.uniform(-np.pi, np.pi, count))
    mirror = np.where(rng.random(count) < 0.5, -1.0, 1.0)
    reflect = np.einsum("sij,sj,skj->sik", batch.object_rotation, np.stack([mirror, np.ones(count), np.ones(count)], -1),
                        batch.object_rotation)

    def move(points: np.ndarray) -> np.ndarray:
        local = points - batch.center[:, None]
        return np.einsum("sij,skj->ski", turn, np.einsum("sij,skj->ski", reflect, local) + batch.center[:, None])

    points, complete = move(batch.points.astype(np.float64)), move(batch.complete.astype(np.float64))
    center = np.einsum("sij,sj->si", turn, batch.center)
    frames = [local_frame(cloud, align_to_footprint, 1e-6) for cloud in points]
    frame = np.stack([f for f, _, _ in frames])
    offset = np.stack([c for _, c, _ in frames])
    factor = 1 / np.array([scale for _, _, scale in frames])

    def express(values: np.ndarray) -> np.ndarray:
        return (np.einsum("s...j,sjk->s...k", values - offset.reshape(count, *([1] * (values.ndim - 2)), 3), frame)
                * factor.reshape(count, *([1] * (values.ndim - 1)))).astype(np.float32)

    return PreparedPoses(
        points=express(points), floor_height=((batch.floor_height - offset[:, 2]) * factor).astype(np.float32),
        center=express(center), object_rotation=(frame.transpose(0, 2, 1) @ turn @ batch.object_rotation).astype(np.float32),
        extents=(batch.extents * factor[:, None]).astype(np.float32), complete=express(complete),
        complete_weight=batch.complete_weight, symmetry=batch.symmetry,
        scan_centre=batch.scan_centre + batch.scale[:, None] * np.einsum("sij,sj->si", batch.scan_frame, offset),
        scan_frame=batch.scan_frame @ frame, scale=batch.scale / factor, category=batch.category)


def batch_tensors(batch: PreparedPoses, device: str = "cpu") -> tuple[torch.Tensor, torch.Tensor, PoseTargets]:
    """(P0 (B, n, 3), floor height (B,), targets) of a prepared batch, as tensors."""
    yaws, continuous = symmetry_table(batch.symmetry)

    def tensor(array: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(array, dtype=np.float32), device=device)

    targets = PoseTargets(rotation=tensor(batch.object_rotation.transpose(0, 2, 1)), center=tensor(batch.center),
                          extents=tensor(batch.extents), symmetry_yaws=tensor(yaws),
                          continuous=torch.as_tensor(continuous, device=device), complete=tensor(batch.complete),
                          complete_weight=tensor(batch.complete_weight))
    return tensor(batch.points), tensor(batch.floor_height), targets
