"""RGCN training and held-out samples from the scene-graph datasets (paper §4.3, training).

A scene-graph shard (:mod:`sim.datasets.scene`) gives per room the ground-truth OBBs, stored
noisy OBBs, categories, each object's partial cloud and the layout. A *training* sample draws
fresh box noise like the paper's (:func:`sim.datasets.scene.noisy_boxes`: translation, yaw and
log-scale noise) and turns the whole room about +z by a random angle (our rooms are mostly
axis-aligned; real ones are not), so every pass over a room shows the network a new graph. A
*held-out* sample uses the shard's stored noisy boxes, unturned, so figures are reproducible.

Object nodes carry the classical shape feature — the occupancy descriptor of the object's
partial cloud in its *input* box (:func:`services.perception.classical_pose.occupancy_descriptor`),
exactly what the pose stage serves with the box it estimated — and the category the segmenter
named most. An object the short scan never segmented has an all-zero feature and an unknown
category (no ground truth leaks into the inputs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.catalog import SYMMETRIES
from common.geometry import matrix_to_quat, quat_to_matrix, yaw_matrix
from common.obb import OBB
from services.perception.classical_pose import ClassicalPoseConfig, occupancy_descriptor
from services.perception.rgcn.scene_graph import (
    Room,
    SceneGraph,
    SceneGraphConfig,
    build_scene_graph,
    room_from_layout,
)
from services.perception.rgcn.training.losses import SceneLossConfig, SceneTargets, scene_targets
from sim.datasets.scene import BoxNoiseConfig, noisy_boxes, unpack_graph
from sim.datasets.shards import completed_shards, load_shard, read_manifest


@dataclass(frozen=True)
class SampleConfig:
    """How training samples are drawn from a room."""

    noise: BoxNoiseConfig = field(default_factory=BoxNoiseConfig)
    """Box noise of the training inputs (the dataset's defaults, paper-like)."""
    turn_rooms: bool = True
    """Turn every training room about +z by a uniform random angle."""
    descriptor_cells: int = ClassicalPoseConfig.descriptor_cells
    """Cells per side of the occupancy descriptor (feature size = cells³), as the classical pose serves it."""


@dataclass
class SceneRecord:
    """One room of a scene-graph dataset, world frame (metres)."""

    gt_center: np.ndarray
    """(N, 3) ground-truth box centres."""
    gt_rotation: np.ndarray
    """(N, 4) ground-truth rotations, quaternions (w, x, y, z)."""
    gt_extents: np.ndarray
    """(N, 3) ground-truth extents."""
    noisy_center: np.ndarray
    """(N, 3) the shard's noisy centres."""
    noisy_rotation: np.ndarray
    """(N, 4) the shard's noisy rotations."""
    noisy_extents: np.ndarray
    """(N, 3) the shard's noisy extents."""
    category: np.ndarray
    """(N,) category index of the node: the segmenter's; -1 where it never saw the object."""
    symmetry: list[str]
    """(N,) rotational symmetry of each object's model."""
    points: list[np.ndarray]
    """N partial clouds (P_i, 3), possibly empty."""
    wall_p0: np.ndarray
    """(M, 2) wall ends."""
    wall_p1: np.ndarray
    """(M, 2) wall ends."""
    wall_height: float
    """Wall height, metres."""
    floor: np.ndarray
    """(V, 2) floor polygon."""
    floor_z: float
    """Floor height, metres."""

    @property
    def n_objects(self) -> int:
        return len(self.gt_center)


def load_scene_records(root: Path | str, limit: int | None = None) -> tuple[list[SceneRecord], dict]:
    """The rooms of the completed shards of the scene dataset at ``root`` (at most ``limit``) and its manifest."""
    manifest = read_manifest(root)
    if manifest["kind"] != "scene":
        raise ValueError(f"{root}: expected a scene dataset, got {manifest['kind']!r}")
    symmetries = manifest.get("symmetries", list(SYMMETRIES))
    records: list[SceneRecord] = []
    for path in completed_shards(root):
        shard = load_shard(path)
        for index in range(len(shard["room_seed"])):
            graph = unpack_graph(shard, index)
            records.append(SceneRecord(
                gt_center=graph["gt_center"], gt_rotation=graph["gt_rotation"], gt_extents=graph["gt_extents"],
                noisy_center=graph["noisy_center"], noisy_rotation=graph["noisy_rotation"],
                noisy_extents=graph["noisy_extents"],
                category=graph["seg_category"].astype(np.int64),
                symmetry=[symmetries[s] for s in graph["symmetry"]],
                points=[graph["points"][i, :graph["n_points"][i]].astype(np.float64) for i in range(len(graph["n_points"]))],
                wall_p0=graph["wall_p0"], wall_p1=graph["wall_p1"], wall_height=float(graph["wall_height"]),
                floor=graph["floor"], floor_z=float(graph["floor_z"])))
            if limit is not None and len(records) >= limit:
                return records, manifest
    return records, manifest


def shape_features(points: list[np.ndarray], center: np.ndarray, rotation: np.ndarray, extents: np.ndarray,
                   cells: int) -> np.ndarray:
    """(N, cells³) occupancy descriptors of each cloud in its box (N, 3), (N, 3, 3), (N, 3); zeros for an empty cloud."""
    features = np.zeros((len(points), cells**3), np.float32)
    quaternions = matrix_to_quat(rotation) if len(points) else np.zeros((0, 4))
    for index, cloud in enumerate(points):
        if len(cloud):
            box = OBB(center=center[index], rotation=quaternions[index], extents=extents[index])
            features[index] = occupancy_descriptor(cloud, box, cells)
    return features


@dataclass
class RoomSample:
    """A graph, its targets, and what evaluation needs."""

    graph: SceneGraph
    targets: SceneTargets
    symmetry: list[str]
    """Per object, for the rotation error."""


def _room(record: SceneRecord, center: np.ndarray, rotation: np.ndarray, extents: np.ndarray, points: list[np.ndarray],
          turn: np.ndarray, cells: int) -> Room:
    """A :class:`Room` of the record's layout turned by ``turn`` (3, 3), with the given boxes and clouds."""
    features = shape_features(points, center, rotation, extents, cells)
    walls_turned = [record.wall_p0 @ turn[:2, :2].T, record.wall_p1 @ turn[:2, :2].T]
    return room_from_layout(center, rotation, extents, features, record.category, walls_turned[0], walls_turned[1],
                            np.full(len(record.wall_p0), record.wall_height), record.floor @ turn[:2, :2].T,
                            record.floor_z)


def room_sample(record: SceneRecord, input_center: np.ndarray, input_rotation: np.ndarray, input_extents: np.ndarray,
                turn_yaw: float, graph_config: SceneGraphConfig, loss_config: SceneLossConfig,
                cells: int) -> RoomSample:
    """The sample of a room whose input boxes are given (world, quaternions), everything turned by ``turn_yaw``."""
    turn = yaw_matrix(turn_yaw)
    points = [cloud @ turn.T for cloud in record.points]
    gt = (record.gt_center @ turn.T, turn @ quat_to_matrix(record.gt_rotation), record.gt_extents)
    inputs = (input_center @ turn.T, turn @ quat_to_matrix(input_rotation), input_extents)
    room = _room(record, *inputs, points, turn, cells)
    graph = build_scene_graph(room, graph_config)
    gt_room = Room(center=gt[0], rotation=gt[1], extents=gt[2], feature=room.feature, category=room.category,
                   walls=room.walls, floor=room.floor, floor_z=room.floor_z)
    return RoomSample(graph=graph, targets=scene_targets(gt_room, graph, graph_config, loss_config),
                      symmetry=record.symmetry)


def training_sample(record: SceneRecord, rng: np.random.Generator, config: SampleConfig,
                    graph_config: SceneGraphConfig, loss_config: SceneLossConfig) -> RoomSample:
    """A fresh noisy, turned sample of a training room."""
    center, rotation, extents = noisy_boxes(record.gt_center, record.gt_rotation, record.gt_extents, config.noise, rng)
    turn_yaw = float(rng.uniform(-np.pi, np.pi)) if config.turn_rooms else 0.0
    return room_sample(record, center, rotation, extents, turn_yaw, graph_config, loss_config, config.descriptor_cells)


def held_out_sample(record: SceneRecord, config: SampleConfig, graph_config: SceneGraphConfig,
                    loss_config: SceneLossConfig) -> RoomSample:
    """The sample of a held-out room with the shard's stored noisy boxes, unturned."""
    return room_sample(record, record.noisy_center, record.noisy_rotation, record.noisy_extents, 0.0, graph_config,
                       loss_config, config.descriptor_cells)
