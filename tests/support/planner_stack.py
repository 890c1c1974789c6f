"""Stand-in services around the real planner and recorder for their Zenoh tests (run as child processes).

- ``StubCapture`` ("capture-stub"): answers each NavGoal with NavStatus "reached" and a ViewDone
  (with ``STUB_LOSE_GOAL_0`` in the env, it and ``StubFusion`` miss the first goal 0, as if it was
  put before the route to them existed); it declares the "capture" liveliness token the planner waits for only once the file named by
  ``STUB_GO_FILE`` (env) exists, so a test can subscribe before the scan starts.
- ``StubFusion`` ("fusion"): answers each NavGoal k with SceneState k of a 6 m x 4 m room with one
  cabinet — half known before iteration ``STUB_FULL_FROM`` (env, default 1), fully known from then
  on — and serves its latest state (``STUB_FUSION_DROPS_VIEW`` (env): it publishes no state for
  the first goal of that iteration); ``STUB_PRELOAD`` (env) makes it start with the state of that
  iteration, as a fusion restored from its checkpoint would.
- ``StubPerception`` ("perception" worker): pose = the axis-aligned box of the cloud after sleeping
  ``STUB_POSE_DELAY_S`` (env) seconds; relate returns the boxes unchanged.
- ``StubRetrieval`` ("retrieval" worker): places the first catalog model of the category
  (``STUB_CATALOG`` env: the catalog root) in the box.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from planner_rooms import box_scan, room_grid, room_layout, scene_state

from common import keys
from common.catalog import Catalog
from common.messages import NavGoal, NavStatus, ObjectState, PlacedObject, RobotPose, SceneState, ViewDone
from common.obb import OBB
from common.rpc_messages import (
    PoseReply,
    PoseRequest,
    PoseResult,
    RelateReply,
    RelateRequest,
    RetrieveReply,
    RetrieveRequest,
)
from common.runtime import Service

CABINET = OBB.from_yaw([2.0, 1.5, 0.4], 0.0, [1.0, 0.5, 0.8])
FOOTPRINT = (1.5, 1.25, 2.5, 1.75)


def stub_state(iteration: int, robot: RobotPose) -> SceneState:
    full_from = int(os.environ.get("STUB_FULL_FROM", "1"))
    known = (lambda xy: np.ones(len(xy), dtype=bool)) if iteration >= full_from else (lambda xy: xy[:, 0] < 3.0)
    grid = room_grid(6.0, 4.0, known=known, footprints=(FOOTPRINT,))
    cabinet = ObjectState(id=1, category_scores={"cabinet": 1.0}, version=1 + iteration, n_frames=1 + iteration,
                          points=box_scan(CABINET, n=1500, side="view").astype(np.float32))
    return scene_state(iteration, grid, room_layout(6.0, 4.0), [cabinet], robot)


def lost(goal: NavGoal, service: Service) -> bool:
    """Whether ``service`` misses this goal: the first goal 0 under ``STUB_LOSE_GOAL_0``."""
    if goal.iteration != 0 or "STUB_LOSE_GOAL_0" not in os.environ or getattr(service, "lost_goal_0", False):
        return False
    service.lost_goal_0 = True
    return True


def dies_moving(goal: NavGoal, service: Service) -> bool:
    """Whether ``service`` dies on the way to this goal (it only said "moving"): the first goal 1
    under ``STUB_CAPTURE_DIES_MOVING``."""
    if goal.iteration != 1 or "STUB_CAPTURE_DIES_MOVING" not in os.environ or getattr(service, "died_moving", False):
        return False
    service.died_moving = True
    return True


class StubCapture(Service):
    name = "capture-stub"

    def configure(self) -> None:
        self.status = self.publisher(keys.NAV_STATUS)
        self.views = self.publisher(keys.VIEW)
        self.subscribe(keys.NAV_GOAL, NavGoal, self.on_goal)
        self.go_file = Path(os.environ["STUB_GO_FILE"])
        self.announced = False
        self.every(0.1, self.announce)

    def announce(self) -> None:
        if not self.announced and self.go_file.exists():
            self.bus.alive(keys.robot_alive(self.robot, "capture"))
            self.announced = True

    def on_goal(self, goal: NavGoal) -> None:
        if lost(goal, self):
            return
        if dies_moving(goal, self):
            self.status.put(NavStatus(iteration=goal.iteration, state="moving", pose=RobotPose(0.6, 0.6, 0.0)))
            return
        pose = goal.target if len(goal.path) else RobotPose(0.6, 0.6, 0.0)
        self.status.put(NavStatus(iteration=goal.iteration, state="reached", pose=pose))
        self.views.put(ViewDone(iteration=goal.iteration, pose=pose))


class StubFusion(Service):
    name = "fusion"

    def configure(self) -> None:
        preload = os.environ.get("STUB_PRELOAD")
        self.latest = stub_state(int(preload), RobotPose(0.6, 0.6, 0.0)) if preload else None
        self.states = self.publisher(keys.FUSION_STATE, large=True)
        self.serve_latest(keys.FUSION_STATE, lambda: self.latest)
        self.subscribe(keys.NAV_GOAL, NavGoal, self.on_goal)

    def on_goal(self, goal: NavGoal) -> None:
        if lost(goal, self) or dies_moving(goal, self):
            return
        drop = os.environ.get("STUB_FUSION_DROPS_VIEW")
        if drop is not None and goal.iteration == int(drop) and not getattr(self, "dropped", False):
            self.dropped = True  # as a fusion restarted mid-view: the view's frames are gone, no state
            return
        time.sleep(0.2)  # the view's frames
        robot = goal.target if len(goal.path) else RobotPose(0.6, 0.6, 0.0)
        self.latest = stub_state(goal.iteration, robot)
        self.states.put(self.latest)


class StubPerception(Service):
    name = "perception"
    per_robot = False

    def configure(self) -> None:
        self.delay_s = float(os.environ.get("STUB_POSE_DELAY_S", "0"))
        self.serve("pose", PoseRequest, self.on_pose)
        self.serve("relate", RelateRequest, self.on_relate)

    def on_pose(self, request: PoseRequest) -> PoseReply:
        time.sleep(self.delay_s)
        results = []
        for scan in request.objects:
            low, high = scan.points.min(axis=0), scan.points.max(axis=0)
            results.append(PoseResult(id=scan.id, obb=OBB.from_yaw((low + high) / 2, 0.0, high - low),
                                       feature=np.zeros(4, dtype=np.float32)))
        return PoseReply(results=results, implementation="stub")

    def on_relate(self, request: RelateRequest) -> RelateReply:
        count = len(request.objects)
        return RelateReply(obbs=[o.obb for o in request.objects],
                           object_ids=np.array([o.id for o in request.objects], dtype=np.int64),
                           correlation=np.eye(count, dtype=np.float32),
                           support=np.array([[o.id, -1] for o in request.objects], dtype=np.int64).reshape(-1, 2),
                           implementation="stub")


class StubRetrieval(Service):
    name = "retrieval"
    per_robot = False

    def configure(self) -> None:
        self.catalog = Catalog.load(Path(os.environ["STUB_CATALOG"]))
        self.serve("retrieve", RetrieveRequest, self.on_retrieve)

    def on_retrieve(self, request: RetrieveRequest) -> RetrieveReply:
        placed = []
        for query in request.queries:
            category = max(query.scan.category_scores, key=query.scan.category_scores.get)
            model = self.catalog.of_category(category)[0]
            placed.append(PlacedObject(id=query.scan.id, category=category, cad_id=model.id,
                                       translation=query.obb.center, rotation=query.obb.rotation,
                                       scale=query.obb.extents / np.array(model.extents), obb=query.obb, score=0.9))
        return RetrieveReply(objects=placed, implementation="stub")
