"""The scan loop of one robot (paper §3; docs/architecture.md): scene state k -> recomposition k -> NBV ->
goal k+1 or scan done.

:class:`ScanLoop` holds the scan's memory — the experts' caches (in its :class:`Recomposer`), the
points earlier goals looked at, the targets the base failed to reach and the spots that blocked
it — and turns each new
SceneState into the messages the planner publishes: Recomposition(k), Interest(k), and
NavGoal(k+1) or ScanDone. It never touches Zenoh: the service feeds it decoded messages and
publishes what it returns, so tests drive it with in-process fake expert pools.

It measures itself: the time spent waiting on experts and the rest (the loop's own cost:
bookkeeping, interest points, NBV, path), reported with every step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from common.messages import Interest, NavGoal, NavStatus, Recomposition, ScanDone, SceneState
from services.planner.baselines import coverage_nbv, frontier_nbv, random_nbv
from services.planner.decision import Decision, NBVConfig, PlanningInput
from services.planner.frontiers import extract_frontiers
from services.planner.interest import InterestConfig, scene_interest
from services.planner.look_around import look_around
from services.planner.methods import method_named
from services.planner.navigation import NavigationConfig, Navigator, blocking_point
from services.planner.nbv import relation_aware_nbv
from services.planner.recomposer import ExpertPool, Recomposer, RecomposerConfig
from services.planner.recorded import recorded_next_view

log = logging.getLogger(__name__)

STRATEGIES: dict[str, Callable[[PlanningInput, NBVConfig], Decision]] = {
    "relation": relation_aware_nbv,
    "frontier": frontier_nbv,
    "coverage": coverage_nbv,
    "random": random_nbv,
    "recording": recorded_next_view,
}
"""Method.nbv -> next-best-view strategy."""


@dataclass
class ScanLoopConfig:
    """The scan loop: which method, how many views, and every algorithm's parameters."""

    method: str = "ours"
    """A name of services.planner.methods.METHODS (docs/architecture.md, Methods)."""
    max_views: int = 40
    """View budget: the scan ends after this many views (goal 0 included)."""
    recompose: RecomposerConfig = field(default_factory=RecomposerConfig)
    interest: InterestConfig = field(default_factory=InterestConfig)
    nbv: NBVConfig = field(default_factory=NBVConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)


@dataclass
class LoopStep:
    """What one scene state produced."""

    recomposition: Recomposition
    interest: Interest
    goal: NavGoal | None
    done: ScanDone | None
    expert_s: float
    """Seconds waiting on experts."""
    own_s: float
    """Seconds of the loop's own work (everything else)."""
    nbv_s: float
    """Part of ``own_s`` spent on interest points, NBV and path."""
    nbv_cpu_s: float
    """CPU seconds of the loop thread for that part (what it costs on an idle core)."""
    failures: list[str]


def decide(planning: PlanningInput, strategy: Callable[[PlanningInput, NBVConfig], Decision],
           config: NBVConfig) -> Decision:
    """The strategy's decision on ``planning``, a look-around in its place when it is blocked."""
    return look_around(planning, strategy(planning, config), config)


def interest_message(iteration: int, planning: PlanningInput, decision: Decision) -> Interest:
    """The Interest message of a planning step."""
    interest = planning.interest
    return Interest(iteration=iteration, frontier_points=interest.frontier.astype(np.float32),
                    object_points=interest.objects.astype(np.float32),
                    relation_points=interest.relations.astype(np.float32),
                    heat_voxels=decision.heat_voxels, heat=decision.heat,
                    candidates=decision.candidates, chosen=decision.chosen)


class ScanLoop:
    """One robot's scan, state by state."""

    def __init__(self, config: ScanLoopConfig, perception: ExpertPool, retrieval: ExpertPool,
                 surface_samples: Callable[[str], np.ndarray | None] | None = None):
        if config.max_views < 1:
            raise ValueError(f"max_views: expected >= 1, got {config.max_views}")
        self.config = config
        camera, steepest = config.nbv.camera, max(config.nbv.camera.pitch_deg, config.nbv.look_around.pitch_deg)
        self.navigation = replace(config.navigation, blind_radius_m=max(config.navigation.blind_radius_m,
                                                                        camera.nearest_floor_m(steepest)))
        """The navigation settings, the blind ring widened to what the camera cannot see."""
        self.method = method_named(config.method)
        self.strategy = STRATEGIES[self.method.nbv]
        self.recomposer = Recomposer(perception, retrieval, self.method, config.recompose)
        self.surface_samples = surface_samples
        self.object_points: dict = {}
        """Object points of unchanged objects (see object_points)."""
        self.looked_at: list[np.ndarray] = []
        """Floor positions of the points earlier goals looked at."""
        self.looked_around: list[np.ndarray] = []
        """x, y, yaw of the look-around views sent."""
        self.failed_targets: list[np.ndarray] = []
        """Targets the base failed to reach."""
        self.blocked_points: list[np.ndarray] = []
        """Where the base met an obstacle it had not been told of (navigation.blocking_point)."""
        self.goals: dict[int, NavGoal] = {}
        self.last_iteration = -1
        self.last_view: int | None = None
        """The iteration capture said was its camera's last (a recording's end)."""
        self.done: ScanDone | None = None

    def initial_goal(self) -> NavGoal:
        """Goal 0: capture where the robot stands (empty path)."""
        goal = NavGoal(iteration=0, camera_pitch=self.config.nbv.camera.pitch, path=np.zeros((0, 2)),
                       reason="initial")
        self.goals[0] = goal
        return goal

    def on_status(self, status: NavStatus) -> None:
        """Remember targets the base could not reach, so they are not chosen again, and the spot
        that blocked it, so no path runs through it again; and the camera's last view, if it has one."""
        if status.last_view and status.state != "moving":
            self.last_view = status.iteration
        goal = self.goals.get(status.iteration)
        if status.state == "failed" and goal is not None and len(goal.path):
            self.failed_targets.append(np.array([goal.target.x, goal.target.y]))
            config = self.config.navigation
            blocked = blocking_point(goal.path, np.array([status.pose.x, status.pose.y]),
                                     config.robot_radius_m + config.blocked_radius_m / 2)
            if blocked is not None:
                self.blocked_points.append(blocked)
            log.warning("goal %d failed (%s); its target is avoided from now on", status.iteration, status.detail)

    def stop(self, reason: str) -> ScanDone | None:
        """End the scan now, for ``reason`` (an operator's stop): the ScanDone to publish, or None
        when it had ended already. States that come later are ignored."""
        if self.done is not None:
            return None
        self.done = ScanDone(iterations=self.last_iteration + 1, reason=reason)
        return self.done

    def on_state(self, state: SceneState) -> LoopStep | None:
        """Handle scene state k; None for a state already handled or after the scan ended."""
        if self.done is not None or state.iteration <= self.last_iteration:
            return None
        started = time.perf_counter()
        self.last_iteration = state.iteration
        step = self.recomposer.update(state)
        planning_started, planning_cpu = time.perf_counter(), time.thread_time()
        planning, decision = self.plan(state, step.recomposition)
        goal, done = self.next_goal(state, decision)
        finished, finished_cpu = time.perf_counter(), time.thread_time()
        return LoopStep(recomposition=step.recomposition, interest=interest_message(state.iteration, planning, decision),
                        goal=goal, done=done, expert_s=step.expert_s,
                        own_s=(finished - started) - step.expert_s, nbv_s=finished - planning_started,
                        nbv_cpu_s=finished_cpu - planning_cpu, failures=step.failures)

    def plan(self, state: SceneState, recomposition: Recomposition) -> tuple[PlanningInput, Decision]:
        """The planning step of ``state`` and its ``recomposition``: what the strategy sees (this
        scan's history included) and what it decides. Changes nothing but the object-point cache."""
        navigator = Navigator(state.grid, state.robot_pose, self.navigation,
                              np.array(self.failed_targets).reshape(-1, 2), np.array(self.blocked_points).reshape(-1, 2))
        frontiers = extract_frontiers(state.grid.cells, navigator.frame, self.config.interest.frontier)
        interest = scene_interest(state, recomposition, frontiers, self.method, self.config.interest,
                                  self.surface_samples, self.object_points)
        planning = PlanningInput(navigator=navigator, floor_z=state.layout.floor_z, frontiers=frontiers,
                                 interest=interest, looked_at=np.array(self.looked_at).reshape(-1, 2),
                                 looked_around=np.array(self.looked_around).reshape(-1, 3))
        return planning, decide(planning, self.strategy, self.config.nbv)

    def next_goal(self, state: SceneState, decision: Decision) -> tuple[NavGoal | None, ScanDone | None]:
        """The NavGoal of ``decision`` on ``state`` (remembered in the scan's history), or the
        ScanDone that ends the scan."""
        views = state.iteration + 1
        if self.last_view is not None and state.iteration >= self.last_view:
            self.done = ScanDone(iterations=views, reason="the recording ended")
        elif decision.goal is None:
            self.done = ScanDone(iterations=views, reason=decision.done_reason)
        elif views >= self.config.max_views:
            self.done = ScanDone(iterations=views, reason="view budget spent")
        if self.done is not None:
            return None, self.done
        chosen = decision.goal
        pitch = self.config.nbv.camera.pitch if chosen.camera_pitch is None else chosen.camera_pitch
        goal = NavGoal(iteration=state.iteration + 1, target=chosen.target, camera_pitch=pitch,
                       path=chosen.path.waypoints, reason=chosen.reason)
        self.goals[goal.iteration] = goal
        if chosen.in_place:
            self.looked_around.append(np.array([chosen.target.x, chosen.target.y, chosen.target.yaw]))
        else:
            self.looked_at.append(chosen.focus_xy)
        return goal, None


def describe(step: LoopStep) -> dict[str, object]:
    """Log fields of one step."""
    fields: dict[str, object] = {"iteration": step.recomposition.iteration, "objects": len(step.recomposition.objects),
                                 "expert_ms": round(step.expert_s * 1e3, 1), "own_ms": round(step.own_s * 1e3, 1),
                                 "nbv_ms": round(step.nbv_s * 1e3, 1)}
    if step.goal is not None:
        fields.update(goal=step.goal.iteration, reason=step.goal.reason,
                      path_m=round(float(np.linalg.norm(np.diff(step.goal.path, axis=0), axis=1).sum()), 2)
                      if len(step.goal.path) > 1 else 0.0)
    if step.done is not None:
        fields.update(done=step.done.reason)
    if step.failures:
        fields.update(failures="; ".join(step.failures))
    return fields
