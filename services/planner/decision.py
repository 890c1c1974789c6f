"""What every next-best-view strategy takes and returns (paper §5; baselines of §6.4).

A strategy is a function ``(PlanningInput, NBVConfig) -> Decision``: the input holds one scene
state's navigator, frontiers and interest points plus the scan's history (points already looked
at); the decision holds the candidates it weighed (for the Interest message), the chosen goal
with its A* path, or the reason the scan is over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.grid_search import GridPath
from common.messages import RobotPose, ViewCandidate
from services.planner.frontiers import Frontier
from services.planner.heatmap import CandidateConfig, HeatmapConfig
from services.planner.navigation import Navigator
from services.planner.viewpoints import ViewCameraConfig, ViewpointConfig


@dataclass
class FrontierBaselineConfig:
    """explore_lite's frontier cost: potential_scale * distance - gain_scale * size."""

    potential_scale: float = 3.0
    """Weight of the travel cost (explore_lite default)."""
    gain_scale: float = 1.0
    """Weight of the frontier size (explore_lite default)."""
    min_size_m: float = 0.5
    """Frontiers smaller than this are ignored, metres (explore_lite's min_frontier_size)."""
    approach_m: float = 1.5
    """The goal is the valid cell nearest the frontier's middle within this distance, metres."""


@dataclass
class CoverageConfig:
    """AsyncScan-style coverage: newly visible unknown floor area per travel cost."""

    position_step_m: float = 0.5
    """Candidate base positions on a lattice of this spacing over the reachable cells, metres."""
    headings: int = 8
    """Candidate headings per position."""
    ray_step_deg: float = 3.0
    """Angle between the 2D visibility rays, degrees."""
    cost_offset_m: float = 1.0
    """Added to the travel cost so the current position has a finite utility, metres."""
    min_gain_m2: float = 1.0
    """The scan ends when no view would reveal this much unknown floor, m²."""
    max_candidates: int = 8
    """Best views reported in the Interest message."""


@dataclass
class RandomBaselineConfig:
    """Random reachable views (positions on the coverage lattice, uniform headings)."""

    seed: int = 0
    """Seeds the draws, with the number of views so far."""
    max_draws: int = 16
    """Views drawn per step; the first with a path is taken."""


@dataclass
class LookAroundConfig:
    """Turning in place with the camera tilted down, when the views wanted cannot be reached yet."""

    pitch_deg: float = 50.0
    """Camera tilt of a look-around view, degrees: the D435i then sees the floor from about 0.3 m to
    2.4 m, the ring the usual tilt misses, which links the robot's own disc to the space seen farther."""
    headings: int = 8
    """Headings tried around the robot (45° apart: the views overlap)."""
    repeat_radius_m: float = 0.3
    """A heading already looked at from within this distance is not tried again, metres."""


@dataclass
class NBVConfig:
    """Every next-best-view strategy's parameters."""

    heatmap: HeatmapConfig = field(default_factory=HeatmapConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    viewpoint: ViewpointConfig = field(default_factory=ViewpointConfig)
    camera: ViewCameraConfig = field(default_factory=ViewCameraConfig)
    revisit_radius_m: float = 0.5
    """A candidate point this close to one already looked at is not chosen again (its frontier
    did not go away), metres — our guard against re-choosing an unobservable frontier."""
    frontier_baseline: FrontierBaselineConfig = field(default_factory=FrontierBaselineConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    random_baseline: RandomBaselineConfig = field(default_factory=RandomBaselineConfig)
    look_around: LookAroundConfig = field(default_factory=LookAroundConfig)


@dataclass
class InterestPoints:
    """The three kinds of interest points (paper §5.1), world frame (m)."""

    frontier: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(N, 3) frontier points, on the floor."""
    objects: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(M, 3) object points."""
    relations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(R, 3) relation points."""


@dataclass
class PlanningInput:
    """One planning step's view of the scene and of the scan so far."""

    navigator: Navigator
    floor_z: float
    frontiers: list[Frontier]
    interest: InterestPoints
    looked_at: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """(E, 2) floor positions of the points earlier goals looked at."""
    looked_around: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(L, 3) x, y, yaw of the look-around views taken so far."""


@dataclass
class ViewGoal:
    """The chosen next view."""

    target: RobotPose
    path: GridPath
    reason: str
    """What the view is for, e.g. "frontier+object"."""
    focus_xy: np.ndarray
    """(2,) the point it looks at (remembered in the history)."""
    camera_pitch: float | None = None
    """Camera tilt of this view, radians (None: the configured one)."""
    in_place: bool = False
    """A turn in place to look around (remembered as such, not as a point looked at)."""


@dataclass
class Decision:
    """A strategy's answer."""

    candidates: list[ViewCandidate] = field(default_factory=list)
    chosen: int = -1
    """Index into ``candidates``; -1 when the scan is over."""
    goal: ViewGoal | None = None
    done_reason: str = ""
    blocked: bool = False
    """No goal although views are wanted: none of them is reachable (yet)."""
    heat_voxels: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(V, 3) centres of the voxels with non-zero heat."""
    heat: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(V,) their heat."""


def view_candidate(xy: np.ndarray, yaw: float, pitch: float, heat: float, cost_m: float) -> ViewCandidate:
    """The wire record of a weighed view; an infinite cost is sent as -1 (unreachable)."""
    return ViewCandidate(target=RobotPose(x=float(xy[0]), y=float(xy[1]), yaw=float(yaw)), camera_pitch=pitch,
                         heat=float(heat), cost=float(cost_m) if math.isfinite(cost_m) else -1.0)


def first_with_path(order: list[int], goals: list[tuple[np.ndarray, float, str, np.ndarray] | None],
                    navigator: Navigator) -> tuple[int, ViewGoal | None]:
    """The first candidate of ``order`` whose goal has an A* path, with that path.

    ``goals[i]`` is (xy, yaw, reason, focus point) of candidate i, or None when it has no valid view.
    """
    for index in order:
        if goals[index] is None:
            continue
        xy, yaw, reason, focus = goals[index]
        path = navigator.path_to(xy)
        if path.reachable:
            return index, ViewGoal(target=RobotPose(x=float(xy[0]), y=float(xy[1]), yaw=float(yaw)), path=path,
                                   reason=reason, focus_xy=np.asarray(focus, dtype=np.float64)[:2])
    return -1, None
