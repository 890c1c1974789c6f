"""The recomposition half of the scan loop: pose, relate and retrieve over the expert pools (paper §3-4).

On each scene state the :class:`Recomposer` asks perception for the pose of the objects that are
new or whose cloud changed (by fusion's object version; the rest come from its cache), asks it to
refine all boxes jointly with their relations and the layout, and asks retrieval for a CAD model
for every object whose cloud or refined box changed. Batches are split over the live workers of
each pool (``WorkerPool.map``), so more workers give more throughput. An expert that fails
(timeout after the pool's retries, no worker, an error reply) costs only freshness: the step
goes on with the cached results and says what failed.

It is plain Python over any object with the ``WorkerPool`` calling interface, so it runs in tests
without Zenoh.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Protocol, TypeVar

import numpy as np

from common.codec import Message
from common.messages import Layout, ObjectState, PlacedObject, Recomposition, Relations, SceneState
from common.obb import OBB
from common.rpc import RpcFailure
from common.rpc_messages import (
    GraphObject,
    ObjectScan,
    PoseReply,
    PoseRequest,
    PoseResult,
    RelateReply,
    RelateRequest,
    RetrievalQuery,
    RetrieveReply,
    RetrieveRequest,
)
from services.planner.methods import Method

log = logging.getLogger(__name__)
R = TypeVar("R", bound=Message)


class ExpertPool(Protocol):
    """The calling side of an expert pool (:class:`common.rpc.WorkerPool`)."""

    def map(self, method: str, requests: list[Message], reply_type: type[R], *,
            timeout_s: float | None = None) -> list[R]: ...

    def workers(self) -> list[str]: ...


@dataclass
class RecomposerConfig:
    """Expert calls of the loop."""

    pose_timeout_s: float = 30.0
    """Per attempt, seconds (the pool retries on another worker)."""
    relate_timeout_s: float = 30.0
    """Per attempt, seconds."""
    retrieve_timeout_s: float = 60.0
    """Per attempt, seconds."""
    refit_move_m: float = 0.02
    """Retrieve again when an object's refined box centre moved more than this, metres."""
    refit_turn_deg: float = 2.0
    """... or turned more than this, degrees."""
    refit_resize_m: float = 0.02
    """... or an extent changed more than this, metres."""
    retrieval_picks_facing: bool = True
    """Send boxes to retrieval with ``front_known`` false, so that it chooses the model's facing
    among the turns its symmetry allows by matching the shape (True), rather than taking the pose
    network's front as given (False)."""


@dataclass
class RecomposeStep:
    """One recomposition and what it cost."""

    recomposition: Recomposition
    expert_s: float = 0.0
    """Seconds spent waiting on experts."""
    posed: int = 0
    retrieved: int = 0
    failures: list[str] = field(default_factory=list)
    """One line per failed expert call."""


def split_batches(items: list, parts: int) -> list[list]:
    """``items`` in at most ``parts`` contiguous batches of nearly equal size (no empty batch)."""
    parts = max(1, min(parts, len(items)))
    bounds = np.linspace(0, len(items), parts + 1).round().astype(int)
    return [items[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def dominant_category(scores: dict[str, float]) -> str:
    """The category with the most votes ("" when none)."""
    return max(sorted(scores), key=lambda c: scores[c]) if scores else ""


def box_changed(old: OBB, new: OBB, config: RecomposerConfig) -> bool:
    """True when a refined box moved, turned or resized beyond the refit thresholds."""
    turn = abs((old.yaw - new.yaw + math.pi) % (2 * math.pi) - math.pi)
    return bool(np.linalg.norm(old.center - new.center) > config.refit_move_m
                or turn > math.radians(config.refit_turn_deg)
                or np.abs(old.extents - new.extents).max() > config.refit_resize_m)


def _scan(obj: ObjectState) -> ObjectScan:
    return ObjectScan(id=obj.id, points=obj.points, category_scores=dict(obj.category_scores))


class Recomposer:
    """Experts' results for the current scene state, cached across states."""

    def __init__(self, perception: ExpertPool, retrieval: ExpertPool, method: Method, config: RecomposerConfig):
        self.perception, self.retrieval = perception, retrieval
        self.method, self.config = method, config
        self.poses: dict[int, tuple[int, PoseResult]] = {}
        """Object id -> (cloud version, pose result)."""
        self.refined: dict[int, OBB] = {}
        """Object id -> box after the last successful relate."""
        self.relations = Relations()
        self.placements: dict[int, tuple[int, OBB, PlacedObject]] = {}
        """Object id -> (cloud version, box it was fitted to, placement)."""

    def _call(self, step: RecomposeStep, pool: ExpertPool, method: str, requests: list[Message],
              reply_type: type[R], timeout_s: float) -> list[R] | None:
        started = time.monotonic()
        try:
            return pool.map(method, requests, reply_type, timeout_s=timeout_s)
        except RpcFailure as exc:
            step.failures.append(f"{method}: {exc}")
            log.warning("%s failed; continuing with cached results: %s", method, exc)
            return None
        finally:
            step.expert_s += time.monotonic() - started

    def update(self, state: SceneState) -> RecomposeStep:
        """Pose, relate and retrieve for ``state``; the Recomposition of its iteration."""
        step = RecomposeStep(Recomposition(iteration=state.iteration, layout=state.layout))
        current = {obj.id: obj for obj in state.objects}
        for cache in (self.poses, self.refined, self.placements):
            for gone in set(cache) - set(current):
                del cache[gone]
        self._pose(state, step)
        boxes = self._relate(state, step)
        self._retrieve(current, boxes, step)
        step.recomposition.objects = [replace(self.placements[i][2], estimate=self.poses[i][1].obb if i in self.poses
                                              else self.placements[i][2].obb)
                                      for i in current if i in self.placements]
        step.recomposition.relations = self.relations
        return step

    def _pose(self, state: SceneState, step: RecomposeStep) -> None:
        changed = [o for o in state.objects if o.id not in self.poses or self.poses[o.id][0] != o.version]
        if not changed:
            return
        batches = split_batches(changed, len(self.perception.workers()))
        requests = [PoseRequest(objects=[_scan(o) for o in batch], floor_z=state.layout.floor_z,
                                preset=self.method.pose_preset) for batch in batches]
        replies = self._call(step, self.perception, "pose", requests, PoseReply, self.config.pose_timeout_s)
        if replies is None:
            return
        versions = {o.id: o.version for o in changed}
        for reply in replies:
            for result in reply.results:
                if result.id in versions:
                    self.poses[result.id] = (versions[result.id], result)
                    step.posed += 1

    def _relate(self, state: SceneState, step: RecomposeStep) -> dict[int, OBB]:
        """Refined boxes of the posed objects (pose boxes where relate is off or failed)."""
        posed = [o for o in state.objects if o.id in self.poses]
        boxes = {o.id: self.poses[o.id][1].obb for o in posed}
        if not self.method.relate or not posed:
            self.relations = Relations(object_ids=np.array(list(boxes), dtype=np.int64),
                                       correlation=np.zeros((len(boxes),) * 2, dtype=np.float32))
            return boxes
        request = RelateRequest(
            objects=[GraphObject(id=o.id, category=dominant_category(o.category_scores), obb=boxes[o.id],
                                 feature=self.poses[o.id][1].feature) for o in posed],
            layout=state.layout if self.method.layout_in_relate else Layout(), preset=self.method.relate_preset)
        replies = self._call(step, self.perception, "relate", [request], RelateReply, self.config.relate_timeout_s)
        reply = replies[0] if replies else None
        if reply is not None and len(reply.obbs) != len(posed):
            step.failures.append(f"relate: {len(reply.obbs)} boxes for {len(posed)} objects")
            reply = None
        if reply is None:
            for object_id in boxes:
                if object_id in self.refined:
                    boxes[object_id] = self.refined[object_id]
            self.relations = _relations_of(self.relations, list(boxes))
            return boxes
        self.refined = {o.id: box for o, box in zip(posed, reply.obbs, strict=True)}
        self.relations = Relations(support=reply.support, object_ids=reply.object_ids, correlation=reply.correlation)
        return dict(self.refined)

    def _retrieval_box(self, box: OBB) -> OBB:
        """The box a retrieval query carries (``RecomposerConfig.retrieval_picks_facing``)."""
        return replace(box, front_known=False) if self.config.retrieval_picks_facing else box

    def _retrieve(self, current: dict[int, ObjectState], boxes: dict[int, OBB], step: RecomposeStep) -> None:
        stale = [i for i, box in boxes.items()
                 if i not in self.placements or self.placements[i][0] != current[i].version
                 or box_changed(self.placements[i][1], box, self.config)]
        if not stale:
            return
        batches = split_batches(stale, len(self.retrieval.workers()))
        requests = [RetrieveRequest(queries=[RetrievalQuery(scan=_scan(current[i]), obb=self._retrieval_box(boxes[i]))
                                             for i in batch],
                                    preset=self.method.retrieve_preset) for batch in batches]
        replies = self._call(step, self.retrieval, "retrieve", requests, RetrieveReply, self.config.retrieve_timeout_s)
        if replies is None:
            return
        for batch, reply in zip(batches, replies, strict=True):
            if len(reply.objects) != len(batch):
                step.failures.append(f"retrieve: {len(reply.objects)} placements for {len(batch)} queries")
                continue
            for object_id, placed in zip(batch, reply.objects, strict=True):
                placed.id = object_id
                self.placements[object_id] = (current[object_id].version, boxes[object_id], placed)
                step.retrieved += 1


def _relations_of(relations: Relations, object_ids: list[int]) -> Relations:
    """``relations`` restricted to ``object_ids`` (missing pairs uncorrelated)."""
    index = {int(i): k for k, i in enumerate(relations.object_ids)}
    ids = np.array(object_ids, dtype=np.int64)
    correlation = np.zeros((len(ids), len(ids)), dtype=np.float32)
    known = [k for k, i in enumerate(object_ids) if i in index]
    rows = [index[object_ids[k]] for k in known]
    correlation[np.ix_(known, known)] = np.asarray(relations.correlation)[np.ix_(rows, rows)]
    support = np.asarray(relations.support, dtype=np.int64).reshape(-1, 2)
    members = set(object_ids) | {-1}
    support = support[[int(c) in members and int(p) in members for c, p in support]].reshape(-1, 2)
    return Relations(support=support, object_ids=ids, correlation=correlation)
