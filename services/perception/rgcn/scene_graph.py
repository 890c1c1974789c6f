"""The scene graph the RGCN reads: objects, walls and the floor, fully connected (paper §4.3).

"Scene graph construction" of §4.3. Nodes, all expressed in the *graph frame* — the world
shifted so that its origin is the centre of the floor polygon's bounding rectangle at floor
height — so the network sees the same graph wherever the room lies (translation invariance):

- object O = (f_O, B_O): the shape feature f (``feature_dim``, from the pose stage), the category
  as a one-hot (zeros when unknown; our addition — the classical shape descriptor does not carry
  the category the way the paper's learned f does) and the 8 OBB corners in the fixed order of
  :mod:`common.obb` (24 numbers);
- wall W = (n_W, c_W, B_W): inward unit normal, centre, and the 4 corners of its rectangle
  (p0 bottom, p1 bottom, p1 top, p0 top);
- floor F = (n_F, c_F, z_F, B_F): up normal, centre, height (0 in the graph frame by construction)
  and, since floor polygons have any number of vertices, the 4 corners of the polygon's
  world-axis-aligned bounding rectangle (counter-clockwise from (min x, min y)).

Edges E_ij = (d_ij, r_ij, Δ_ij, h_ij) of three types: OO (d = centre distance, Δ = c_j - c_i),
OW (d = distance from the object centre to the wall rectangle, Δ = from the centre to the
nearest wall point) and OF (d = height of the centre above the floor, Δ = (0, 0, -d)). r_ij is the
soft volumetric overlap of the two boxes (:mod:`common.relations`, 10³): their IoU for OO; for OW
and OF, where walls and floor are given a small thickness behind their plane
(:func:`common.relations.wall_boxes`; the floor as a slab under the bounding rectangle), the
intersection over the object's volume, since a wall's or the floor's own volume would dwarf an
IoU. h_ij = (sin 4Δψ, cos 4Δψ) of the relative heading Δψ of the sender (box x-axis or wall
direction) seen from the object — (0, 1) exactly when the two are parallel or perpendicular —
and zero for OF. Δ and h are our additions to the paper's (d, r): they tell the message networks
in which direction a neighbour lies and how far the object is turned from alignment with it,
which a network would otherwise have to work out from corner coordinates.

Graphs are numpy per room (:class:`SceneGraph`); :func:`collate` pads a list of them into one
torch :class:`GraphBatch` with masks (the network batches variable-size graphs that way).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.catalog import CATEGORIES
from common.geometry import matrix_yaw
from common.relations import (
    WallGeometry,
    box_corners,
    soft_intersection_volume,
    soft_iou,
    wall_boxes,
    wall_geometry,
)

if TYPE_CHECKING:
    import torch

EDGE_DIM = 7
"""Edge feature size: d, r, Δ (3), quarter-turn relative heading (sin 4Δψ, cos 4Δψ)."""
WALL_DIM = 18
"""Wall node size: normal (3), centre (3), corners (4 x 3)."""
FLOOR_DIM = 19
"""Floor node size: normal (3), centre (3), z (1), corners (4 x 3)."""


@dataclass(frozen=True)
class SceneGraphConfig:
    """How boxes and a layout become a scene graph (paper §4.3)."""

    feature_dim: int = 512
    """Size of the object shape feature f (the classical occupancy descriptor: 8³)."""
    use_category: bool = True
    """Append the category one-hot to the object nodes."""
    wall_thickness_m: float = 0.05
    """Thickness given to walls behind their plane for the IoU edges, metres."""
    floor_thickness_m: float = 0.05
    """Thickness of the floor slab under the floor plane for the IoU edges, metres."""
    iou_resolution: int = 10
    """Grid side of the soft volumetric IoU (paper: 10³)."""

    @property
    def object_dim(self) -> int:
        """Object node size: feature, category one-hot, 8 corners."""
        return self.feature_dim + (len(CATEGORIES) if self.use_category else 0) + 24


@dataclass
class Room:
    """What a scene graph is built from, world frame (metres)."""

    center: np.ndarray
    """(N, 3) object box centres."""
    rotation: np.ndarray
    """(N, 3, 3) object box rotations."""
    extents: np.ndarray
    """(N, 3) object box extents."""
    feature: np.ndarray
    """(N, F) shape features."""
    category: np.ndarray
    """(N,) category index into ``common.catalog.CATEGORIES``; -1 unknown."""
    walls: WallGeometry
    """The walls with inward normals."""
    floor: np.ndarray
    """(V, 2) floor polygon, counter-clockwise (may be empty)."""
    floor_z: float = 0.0
    """Floor height, metres."""


@dataclass
class SceneGraph:
    """One room's graph (module docstring), float32, graph frame."""

    origin: np.ndarray
    """(3,) world position of the graph frame's origin, metres."""
    object_nodes: np.ndarray
    """(N, object_dim)."""
    wall_nodes: np.ndarray
    """(M, WALL_DIM)."""
    floor_node: np.ndarray
    """(FLOOR_DIM,)."""
    oo_edges: np.ndarray
    """(N, N, EDGE_DIM), row i = receiver, column j = sender."""
    ow_edges: np.ndarray
    """(N, M, EDGE_DIM)."""
    of_edges: np.ndarray
    """(N, EDGE_DIM)."""
    center: np.ndarray
    """(N, 3) input box centres, graph frame."""
    rotation: np.ndarray
    """(N, 3, 3) input box rotations."""
    extents: np.ndarray
    """(N, 3) input box extents."""

    @property
    def n_objects(self) -> int:
        return len(self.center)


def room_from_layout(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray, feature: np.ndarray,
                     category: np.ndarray, wall_p0: np.ndarray, wall_p1: np.ndarray, wall_height: np.ndarray,
                     floor: np.ndarray, floor_z: float) -> Room:
    """A :class:`Room` from box arrays and a layout (walls as ends + heights, floor polygon)."""
    floor = np.asarray(floor, dtype=np.float64).reshape(-1, 2)
    return Room(center=np.asarray(center, dtype=np.float64), rotation=np.asarray(rotation, dtype=np.float64),
                extents=np.asarray(extents, dtype=np.float64), feature=np.asarray(feature, dtype=np.float32),
                category=np.asarray(category, dtype=np.int64),
                walls=wall_geometry(wall_p0, wall_p1, wall_height, floor), floor=floor, floor_z=float(floor_z))


def floor_rectangle(room: Room) -> np.ndarray:
    """(4, 2) corners of the floor polygon's bounding rectangle, counter-clockwise from (min x, min y).

    Without a floor polygon, the rectangle around the walls' ends and the object footprints (a
    unit square about the world origin when there is neither).
    """
    if len(room.floor) >= 3:
        points = room.floor
    else:
        footprints = box_corners(room.center, room.rotation, room.extents)[:, :, :2].reshape(-1, 2)
        points = np.concatenate([room.walls.p0, room.walls.p1, footprints])
    if len(points) == 0:
        points = np.array([[-0.5, -0.5], [0.5, 0.5]])
    (x0, y0), (x1, y1) = points.min(axis=0), points.max(axis=0)
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _check_room(room: Room, config: SceneGraphConfig) -> None:
    count = len(room.center)
    shapes = {"center": (room.center.shape, (count, 3)), "rotation": (room.rotation.shape, (count, 3, 3)),
              "extents": (room.extents.shape, (count, 3)), "feature": (room.feature.shape, (count, config.feature_dim)),
              "category": (room.category.shape, (count,))}
    for name, (got, expected) in shapes.items():
        if got != expected:
            raise ValueError(f"{name}: expected {expected}, got {got}")
    if np.any(room.extents <= 0):
        raise ValueError("extents: every box needs positive extents")


def graph_walls(room: Room, origin: np.ndarray) -> WallGeometry:
    """The room's walls shifted into the graph frame of ``origin`` (3,)."""
    walls = room.walls
    return WallGeometry(p0=walls.p0 - origin[:2], p1=walls.p1 - origin[:2], inward=walls.inward, height=walls.height)


@dataclass
class LayoutBoxes:
    """Walls and floor as thin boxes behind their planes, graph frame (for overlap IoUs)."""

    wall_center: np.ndarray
    """(M, 3)."""
    wall_rotation: np.ndarray
    """(M, 3, 3)."""
    wall_extents: np.ndarray
    """(M, 3)."""
    floor_center: np.ndarray
    """(3,) centre of the slab under the floor's bounding rectangle."""
    floor_extents: np.ndarray
    """(3,) extents of the slab (world-axis aligned)."""


def layout_boxes(room: Room, origin: np.ndarray, config: SceneGraphConfig) -> LayoutBoxes:
    """The walls and floor of ``room`` as boxes in the graph frame of ``origin``."""
    wall_center, wall_rotation, wall_extents = wall_boxes(graph_walls(room, origin), 0.0, config.wall_thickness_m)
    rectangle = floor_rectangle(room) - origin[:2]
    low, high = rectangle.min(axis=0), rectangle.max(axis=0)
    thickness = config.floor_thickness_m
    return LayoutBoxes(wall_center=wall_center, wall_rotation=wall_rotation, wall_extents=wall_extents,
                       floor_center=np.array([*(low + high) / 2, -thickness / 2]),
                       floor_extents=np.array([*np.maximum(high - low, 1e-3), thickness]))


def graph_origin(room: Room) -> np.ndarray:
    """(3,) the graph frame's origin: centre of the floor's bounding rectangle, at floor height."""
    return np.array([*floor_rectangle(room).mean(axis=0), room.floor_z])


def paired_overlap(center_a: np.ndarray, rotation_a: np.ndarray, extents_a: np.ndarray, center_b: np.ndarray,
                   rotation_b: np.ndarray, extents_b: np.ndarray, resolution: int = 10, of_a: bool = False) -> np.ndarray:
    """(P,) soft IoU of box a_k with box b_k — or, with ``of_a``, their soft intersection over a_k's volume.

    Only pairs whose bounds meet are integrated (the others are 0).
    """
    reach_a = (np.abs(rotation_a) * (extents_a[:, None, :] / 2)).sum(-1)
    reach_b = (np.abs(rotation_b) * (extents_b[:, None, :] / 2)).sum(-1)
    meet = np.all(np.abs(center_a - center_b) < reach_a + reach_b, axis=-1)
    overlap = np.zeros(len(center_a))
    if meet.any():
        boxes = (center_a[meet], rotation_a[meet], extents_a[meet], center_b[meet], rotation_b[meet], extents_b[meet])
        overlap[meet] = (soft_intersection_volume(*boxes, resolution) / np.prod(boxes[2], axis=-1) if of_a
                         else soft_iou(*boxes, resolution))
    return overlap


def pair_overlap(center_a: np.ndarray, rotation_a: np.ndarray, extents_a: np.ndarray, center_b: np.ndarray,
                 rotation_b: np.ndarray, extents_b: np.ndarray, resolution: int = 10, of_a: bool = False) -> np.ndarray:
    """(A, B) :func:`paired_overlap` of every box of a with every box of b."""
    rows, cols = (index.ravel() for index in np.meshgrid(np.arange(len(center_a)), np.arange(len(center_b)),
                                                         indexing="ij"))
    return paired_overlap(center_a[rows], rotation_a[rows], extents_a[rows], center_b[cols], rotation_b[cols],
                          extents_b[cols], resolution, of_a).reshape(len(center_a), len(center_b))


def object_pair_iou(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray, resolution: int = 10) -> np.ndarray:
    """(N, N) symmetric soft IoU between boxes (N, ...), 0 on the diagonal; each pair is integrated once."""
    rows, cols = np.triu_indices(len(center), k=1)
    upper = paired_overlap(center[rows], rotation[rows], extents[rows], center[cols], rotation[cols], extents[cols],
                           resolution)
    iou = np.zeros((len(center), len(center)))
    iou[rows, cols] = upper
    iou[cols, rows] = upper
    return iou


def _nearest_on_walls(points: np.ndarray, walls: WallGeometry, floor_z: float) -> np.ndarray:
    """(N, M, 3) nearest point of each wall rectangle to each point (N, 3)."""
    along = walls.p1 - walls.p0
    length = np.linalg.norm(along, axis=1)
    t = np.clip(np.einsum("nmc,mc->nm", points[:, None, :2] - walls.p0[None], walls.direction), 0, length)
    xy = walls.p0[None] + t[..., None] * walls.direction[None]
    z = np.clip(points[:, None, 2], floor_z, floor_z + walls.height[None])
    return np.concatenate([xy, z[..., None]], axis=-1)


def _edge(delta: np.ndarray, iou: np.ndarray, heading: np.ndarray | None) -> np.ndarray:
    """Edge features (..., EDGE_DIM) from offsets (..., 3), IoUs (...,) and relative headings (...,) (None: no heading)."""
    turn = (np.stack([np.sin(4 * heading), np.cos(4 * heading)], axis=-1) if heading is not None
            else np.zeros((*iou.shape, 2)))
    return np.concatenate([np.linalg.norm(delta, axis=-1, keepdims=True), iou[..., None], delta, turn], axis=-1)


def build_scene_graph(room: Room, config: SceneGraphConfig | None = None) -> SceneGraph:
    """The scene graph (module docstring) of a room."""
    config = config or SceneGraphConfig()
    _check_room(room, config)
    origin = graph_origin(room)
    center = room.center - origin
    corners = box_corners(center, room.rotation, room.extents)
    count = len(center)
    parts = [room.feature.astype(np.float64)]
    if config.use_category:
        parts.append((room.category[:, None] == np.arange(len(CATEGORIES))[None]).astype(np.float64))
    object_nodes = np.concatenate([*parts, corners.reshape(count, 24)], axis=1)

    walls = graph_walls(room, origin)
    base = np.stack([walls.p0, walls.p1, walls.p1, walls.p0], axis=1)  # (M, 4, 2)
    heights = np.stack([np.zeros_like(walls.height), np.zeros_like(walls.height), walls.height, walls.height], 1)
    wall_corners = np.concatenate([base, heights[..., None]], axis=-1)
    wall_normals = np.concatenate([walls.inward, np.zeros((len(walls.height), 1))], axis=1)
    wall_nodes = np.concatenate([wall_normals, wall_corners.mean(axis=1), wall_corners.reshape(-1, 12)], axis=1)
    local_rectangle = np.concatenate([floor_rectangle(room) - origin[:2], np.zeros((4, 1))], axis=1)
    floor_node = np.concatenate([[0.0, 0.0, 1.0], local_rectangle.mean(axis=0), [0.0], local_rectangle.reshape(-1)])

    resolution = config.iou_resolution
    oo_iou = object_pair_iou(center, room.rotation, room.extents, resolution)
    yaw = matrix_yaw(room.rotation)
    oo_edges = _edge(center[None, :, :] - center[:, None, :], oo_iou, yaw[None, :] - yaw[:, None])
    boxes = layout_boxes(room, origin, config)
    ow_iou = pair_overlap(center, room.rotation, room.extents, boxes.wall_center, boxes.wall_rotation,
                          boxes.wall_extents, resolution, of_a=True)
    ow_edges = _edge(_nearest_on_walls(center, walls, 0.0) - center[:, None, :], ow_iou,
                     walls.yaw[None, :] - yaw[:, None])
    of_iou = pair_overlap(center, room.rotation, room.extents, boxes.floor_center[None], np.eye(3)[None],
                          boxes.floor_extents[None], resolution, of_a=True)
    below = np.zeros((count, 3))
    below[:, 2] = -center[:, 2]
    of_edges = _edge(below, of_iou[:, 0], None)

    as32 = np.float32
    return SceneGraph(origin=origin, object_nodes=object_nodes.astype(as32), wall_nodes=wall_nodes.astype(as32),
                      floor_node=floor_node.astype(as32), oo_edges=oo_edges.astype(as32),
                      ow_edges=ow_edges.reshape(count, len(walls.height), EDGE_DIM).astype(as32),
                      of_edges=of_edges.astype(as32), center=center.astype(as32),
                      rotation=room.rotation.astype(as32), extents=room.extents.astype(as32))


@dataclass
class GraphBatch:
    """Scene graphs padded to the largest (B graphs, N objects, M walls); torch tensors."""

    object_nodes: torch.Tensor
    """(B, N, object_dim)."""
    object_mask: torch.Tensor
    """(B, N) bool, true for real objects."""
    wall_nodes: torch.Tensor
    """(B, M, WALL_DIM)."""
    wall_mask: torch.Tensor
    """(B, M) bool."""
    floor_node: torch.Tensor
    """(B, FLOOR_DIM)."""
    oo_edges: torch.Tensor
    """(B, N, N, EDGE_DIM)."""
    ow_edges: torch.Tensor
    """(B, N, M, EDGE_DIM)."""
    of_edges: torch.Tensor
    """(B, N, EDGE_DIM)."""
    center: torch.Tensor
    """(B, N, 3) input box centres, graph frame (padding: 0)."""
    rotation: torch.Tensor
    """(B, N, 3, 3) input box rotations (padding: identity)."""
    extents: torch.Tensor
    """(B, N, 3) input box extents (padding: 1)."""

    def to(self, device) -> GraphBatch:
        return GraphBatch(**{name: value.to(device) for name, value in vars(self).items()})


def collate(graphs: list[SceneGraph]) -> GraphBatch:
    """One padded :class:`GraphBatch` of scene graphs."""
    import torch

    if not graphs:
        raise ValueError("collate: expected at least one graph")
    n = max(1, max(g.n_objects for g in graphs))
    m = max(1, max(len(g.wall_nodes) for g in graphs))
    b = len(graphs)

    def padded(name: str, shape: tuple[int, ...], fill: np.ndarray | float = 0.0) -> torch.Tensor:
        out = np.empty((b, *shape), np.float32)
        out[...] = fill
        for k, graph in enumerate(graphs):
            value = getattr(graph, name)
            out[(k, *(slice(0, s) for s in value.shape))] = value
        return torch.from_numpy(out)

    object_mask = torch.zeros(b, n, dtype=torch.bool)
    wall_mask = torch.zeros(b, m, dtype=torch.bool)
    for k, graph in enumerate(graphs):
        object_mask[k, :graph.n_objects] = True
        wall_mask[k, :len(graph.wall_nodes)] = True
    object_dim = graphs[0].object_nodes.shape[1]
    return GraphBatch(object_nodes=padded("object_nodes", (n, object_dim)), object_mask=object_mask,
                      wall_nodes=padded("wall_nodes", (m, WALL_DIM)), wall_mask=wall_mask,
                      floor_node=padded("floor_node", (FLOOR_DIM,)),
                      oo_edges=padded("oo_edges", (n, n, EDGE_DIM)), ow_edges=padded("ow_edges", (n, m, EDGE_DIM)),
                      of_edges=padded("of_edges", (n, EDGE_DIM)), center=padded("center", (n, 3)),
                      rotation=padded("rotation", (n, 3, 3), np.eye(3, dtype=np.float32)),
                      extents=padded("extents", (n, 3), 1.0))
