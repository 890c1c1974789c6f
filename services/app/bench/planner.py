"""``recompose bench planner``: the cost of the scan loop's own work and of the next-best view (issue 9).

Setting: a 10 m x 10 m room at 5 cm cells (grid 208 x 208 with the walls), its west 6 m seen,
with 20 catalog objects (4 tables and 4 nightstands each carrying a lamp, and 4 others on the floor),
each scanned from one side (the half of its catalog surface sample facing the robot). The
recomposition places every object's model with a yaw error of up to 10° (and each lamp up to 8 cm
into or above its stand), so there are object and relation interest points; relations are Eq. 9 on the boxes. The planner's :class:`ScanLoop` runs
on this state repeatedly, every object's cloud version bumped each time (so pose and retrieve run
for all of them: the loop's worst case), with in-process experts that answer from the scene at once.

Figures (medians over the iterations):
- ``nbv_ms``: the relation-aware NBV whole — navigator (inflation, one-to-all travel costs),
  frontiers, object and relation points (every object's, none cached), heatmap, candidates,
  viewpoints, A* path (target 200 ms); ``nbv_cpu_ms`` is its CPU time (the machine is shared,
  ``load_average`` says how busy it was);
- ``loop_overhead_ms``: everything the loop does apart from waiting on experts (NBV included);
  ``loop_bookkeeping_ms`` is that minus the NBV (caches, requests, recomposition);
- ``encode_ms``: encoding the Recomposition, Interest and NavGoal for publishing;
- ``frontier_nbv_ms``, ``coverage_nbv_ms``: the baselines' planning on the same state.
"""

from __future__ import annotations

import math
import os
import tempfile
import time

import numpy as np
from scipy import ndimage

from common import relations
from common.catalog import Catalog
from common.codec import encode
from common.geometry import yaw_to_quat
from common.messages import (
    FREE,
    OBSTACLE,
    UNKNOWN,
    Layout,
    ObjectState,
    OccupancyGrid,
    PlacedObject,
    RobotPose,
    SceneState,
    Wall,
)
from common.obb import OBB
from common.rpc_messages import PoseReply, PoseResult, RelateReply, RetrieveReply
from services.planner.loop import ScanLoop, ScanLoopConfig
from services.planner.object_points import placed_points

ROOM_M = 10.0
RESOLUTION_M = 0.05
SEEN_UP_TO_X_M = 6.0
ROBOT = RobotPose(1.0, 1.0, 0.5)


class SceneExperts:
    """In-process stand-ins for both expert pools that answer from the benchmark scene instantly."""

    def __init__(self, boxes: dict[int, OBB], placements: dict[int, PlacedObject]):
        self.boxes, self.placements = boxes, placements

    def workers(self) -> list[str]:
        return ["bench"]

    def map(self, method, requests, reply_type, *, timeout_s=None):
        return [getattr(self, method)(request) for request in requests]

    def pose(self, request):
        return PoseReply(results=[PoseResult(id=o.id, obb=self.boxes[o.id], feature=np.zeros(64, np.float32))
                                  for o in request.objects])

    def relate(self, request):
        boxes = [o.obb for o in request.objects]
        ids = np.array([o.id for o in request.objects], dtype=np.int64)
        center, rotation, extents = relations.boxes_of(boxes)
        parents = relations.support_parents(center, rotation, extents)
        support = np.column_stack([ids, np.where(parents >= 0, ids[np.maximum(parents, 0)], -1)])
        correlation = relations.correlation_ground_truth(center, rotation, extents, parents).astype(np.float32)
        return RelateReply(obbs=boxes, object_ids=ids, correlation=correlation, support=support)

    def retrieve(self, request):
        return RetrieveReply(objects=[self.placements[q.scan.id] for q in request.queries])


def _layout() -> Layout:
    corners = np.array([[0, 0], [ROOM_M, 0], [ROOM_M, ROOM_M], [0, ROOM_M]], dtype=np.float64)
    return Layout(floor=corners, walls=[Wall(p0=corners[i], p1=corners[(i + 1) % 4], height=2.6) for i in range(4)])


def _objects(catalog: Catalog, rng: np.random.Generator) -> list[tuple[str, OBB]]:
    """(cad id, box) of the 20 objects: 8 supporters each with a lamp, then 4 more floor objects."""
    lamp = catalog.of_category("lamp")[0]
    lattice = [(x, y) for y in (1.8, 4.2, 6.6, 9.0) for x in (1.8, 4.3, 6.8, 9.0)]
    order = rng.permutation(len(lattice))
    floor_categories = ["table"] * 4 + ["nightstand"] * 4 + ["chair", "sofa", "cabinet", "bookshelf"]
    objects = []
    for index, category in enumerate(floor_categories):
        model = catalog.of_category(category)[0]
        x, y = lattice[order[index]]
        yaw = rng.integers(4) * math.pi / 2
        extents = np.minimum(np.array(model.extents), [1.6, 1.6, 2.0])
        objects.append((model.id, OBB.from_yaw([x, y, extents[2] / 2], yaw, extents)))
        if index < 8:
            objects.append((lamp.id, OBB.from_yaw([x, y, extents[2] + lamp.extents[2] / 2], yaw, lamp.extents)))
    return objects


def benchmark_state(catalog: Catalog, seed: int = 0) -> tuple[SceneState, SceneExperts]:
    """The benchmark's SceneState and the experts answering for it."""
    rng = np.random.default_rng(seed)
    margin = 0.2
    size = int(round((ROOM_M + 2 * margin) / RESOLUTION_M))
    origin = np.array([-margin, -margin])
    rows, cols = np.indices((size, size))
    xy = origin + (np.stack([cols, rows], -1) + 0.5) * RESOLUTION_M
    inside = (xy[..., 0] > 0) & (xy[..., 0] < ROOM_M) & (xy[..., 1] > 0) & (xy[..., 1] < ROOM_M)
    solid = ~inside & (np.abs(xy[..., 0] - ROOM_M / 2) < ROOM_M / 2 + 0.05) & (np.abs(xy[..., 1] - ROOM_M / 2) < ROOM_M / 2 + 0.05)
    scans, boxes, placements = [], {}, {}
    for object_id, (cad_id, box) in enumerate(_objects(catalog, rng), start=1):
        solid |= box.contains(np.column_stack([xy.reshape(-1, 2), np.full(size * size, box.center[2])])).reshape(size, size)
        model_extents = np.array(catalog.get(cad_id).extents)
        placed = PlacedObject(id=object_id, category=catalog.get(cad_id).category, cad_id=cad_id,
                              translation=box.center, rotation=box.rotation, scale=box.extents / model_extents, obb=box)
        surface = placed_points(catalog.surface_points(cad_id, 4096), placed)
        toward_robot = np.array([ROBOT.x, ROBOT.y]) - box.center[:2]
        facing = (surface[:, :2] - box.center[:2]) @ toward_robot > 0
        scans.append(ObjectState(id=object_id, category_scores={placed.category: 1.0}, version=1, n_frames=3,
                                 points=surface[facing].astype(np.float32)))
        lift = rng.uniform(-0.08, 0.08) if placed.category == "lamp" else 0.0  # a lamp sunk into or floating over its stand
        turned = OBB.from_yaw(box.center + [0.0, 0.0, lift], box.yaw + math.radians(rng.uniform(-10, 10)), box.extents)
        boxes[object_id] = turned
        placed.translation, placed.rotation, placed.obb = turned.center, yaw_to_quat(turned.yaw), turned
        placements[object_id] = placed
    seen = xy[..., 0] < SEEN_UP_TO_X_M
    obstacles = solid & seen
    dilated = ndimage.distance_transform_edt(~obstacles) * RESOLUTION_M <= 0.10
    cells = np.full((size, size), UNKNOWN, dtype=np.uint8)
    cells[seen & inside] = FREE
    cells[seen & dilated] = OBSTACLE
    grid = OccupancyGrid(cells=cells, obstacles=obstacles.astype(np.uint8), origin=origin, resolution=RESOLUTION_M)
    state = SceneState(iteration=0, grid=grid, layout=_layout(), objects=scans, robot_pose=ROBOT)
    return state, SceneExperts(boxes, placements)


def _run_loop(method: str, state: SceneState, experts: SceneExperts, catalog: Catalog, iterations: int) -> dict:
    timings = {"nbv": [], "nbv_cpu": [], "own": [], "encode": [], "object_points": 0, "relation_points": 0,
               "candidates": 0}
    for iteration in range(iterations):
        loop = ScanLoop(ScanLoopConfig(method=method), experts, experts,
                        lambda cad_id: catalog.surface_points(cad_id, 4096))
        step = loop.on_state(state)
        started = time.perf_counter()
        for msg in (step.recomposition, step.interest, step.goal or step.done):
            encode(msg.stamped("bench", "bench", iteration))
        timings["encode"].append(time.perf_counter() - started)
        timings["nbv"].append(step.nbv_s)
        timings["nbv_cpu"].append(step.nbv_cpu_s)
        timings["own"].append(step.own_s)
        timings["object_points"] = len(step.interest.object_points)
        timings["relation_points"] = len(step.interest.relation_points)
        timings["candidates"] = len(step.interest.candidates)
    return timings


def run(quick: bool = False) -> dict[str, float | int | str]:
    """Time the loop and the NBV on the 20-object 10 m x 10 m state."""
    from sim.catalog import build_catalog

    iterations = 4 if quick else 15
    with tempfile.TemporaryDirectory(prefix="recompose-bench-planner-") as root:
        catalog = build_catalog(root, variants_per_category=2, progress=False)
        state, experts = benchmark_state(catalog)
        ours = _run_loop("ours", state, experts, catalog, iterations)
        frontier = _run_loop("frontier", state, experts, catalog, max(2, iterations // 3))
        coverage = _run_loop("coverage", state, experts, catalog, max(2, iterations // 3))

    def median_ms(values: list[float]) -> float:
        return round(float(np.median(values[1:] if len(values) > 1 else values)) * 1e3, 2)  # first: warm-up

    return {
        "nbv_ms": median_ms(ours["nbv"]),
        "nbv_cpu_ms": median_ms(ours["nbv_cpu"]),
        "loop_overhead_ms": median_ms(ours["own"]),
        "loop_bookkeeping_ms": median_ms([o - n for o, n in zip(ours["own"], ours["nbv"], strict=True)]),
        "encode_ms": median_ms(ours["encode"]),
        "frontier_nbv_ms": median_ms(frontier["nbv"]),
        "coverage_nbv_ms": median_ms(coverage["nbv"]),
        "grid_cells": int(state.grid.cells.size),
        "objects": len(state.objects),
        "object_points": ours["object_points"],
        "relation_points": ours["relation_points"],
        "candidates": ours["candidates"],
        "iterations": iterations,
        "load_average": round(os.getloadavg()[0], 2),
    }
