"""The exploration baselines (paper §6.4; docs/architecture.md), on the same grid, navigator and A* paths.

- ``frontier`` (explore_lite-style, Hörner 2016): every frontier of at least ``min_size_m`` gets
  the cost potential_scale · travel - gain_scale · size (explore_lite's defaults 3 and 1, both in
  metres); the robot drives to the valid cell nearest the cheapest frontier's middle and faces it.
  Frontiers whose middle was the focus of an earlier goal are blacklisted, as explore_lite does
  with goals that make no progress.
- ``coverage`` (AsyncScan-style, Guo et al. 2022, reduced to its coverage objective): candidate
  views on a lattice of reachable positions times a few headings; each view's gain is the unknown
  floor area it would newly see (2D rays in the horizontal field of view, stopped by obstacles,
  each sample weighted by the area r·dθ·dr it stands for); the view with the most gain per travel
  cost is chosen, and the scan ends when no view gains ``min_gain_m2``.
- ``random``: a random reachable view, the floor under every curve: a position drawn uniformly
  from the reachable cells (on the coverage lattice) with a heading drawn uniformly, the first
  draw with a path; seeded by the config's seed and the number of views so far, so a restarted
  planner draws the same. The scan ends, like the others', when no frontier is left.

None uses heat: their candidates carry heat 0 in the Interest message.
"""

from __future__ import annotations

import math

import numpy as np

from common.messages import OBSTACLE, UNKNOWN
from services.planner.decision import Decision, NBVConfig, PlanningInput, first_with_path, view_candidate
from services.planner.navigation import Navigator
from services.planner.viewpoints import ViewCameraConfig


def _looked_at(points_xy: np.ndarray, looked_at: np.ndarray, radius_m: float) -> np.ndarray:
    """Mask (N,) of points (N, 2) within ``radius_m`` of a point of ``looked_at`` (E, 2)."""
    points_xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if len(looked_at) == 0:
        return np.zeros(len(points_xy), dtype=bool)
    distance = np.linalg.norm(points_xy[:, None, :] - np.asarray(looked_at)[None, :, :], axis=2)
    return distance.min(axis=1) <= radius_m


def frontier_nbv(inputs: PlanningInput, config: NBVConfig) -> Decision:
    """explore_lite's choice: the frontier with the least potential·travel - gain·size."""
    navigator, settings = inputs.navigator, config.frontier_baseline
    frontiers = [f for f in inputs.frontiers if f.size_m >= settings.min_size_m]
    if not frontiers:
        return Decision(done_reason="no frontier left")
    middles = np.array([f.middle_xy for f in frontiers])
    fresh = ~_looked_at(middles, inputs.looked_at, config.revisit_radius_m)
    decision = Decision()
    goals, scores = [], []
    for frontier, ok in zip(frontiers, fresh, strict=True):
        if not ok:
            continue
        target = navigator.nearest_reachable(frontier.middle_xy, settings.approach_m)
        if target is None:
            decision.candidates.append(view_candidate(frontier.middle_xy, 0.0, config.camera.pitch, 0.0, math.inf))
            goals.append(None)
            scores.append(math.inf)
            continue
        offset = frontier.middle_xy - target
        if np.hypot(*offset) < 1e-6:
            offset = target - navigator.robot_xy
        yaw = math.atan2(offset[1], offset[0])
        travel = float(navigator.cost_at(target)[0])
        decision.candidates.append(view_candidate(target, yaw, config.camera.pitch, 0.0, travel))
        goals.append((target, yaw, "frontier", frontier.middle_xy))
        scores.append(settings.potential_scale * travel - settings.gain_scale * frontier.size_m)
    if not decision.candidates:
        decision.done_reason = "every remaining frontier was looked at"
        return decision
    order = sorted((i for i in range(len(scores)) if math.isfinite(scores[i])), key=lambda i: (scores[i], i))
    decision.chosen, decision.goal = first_with_path(order, goals, navigator)
    if decision.goal is None:
        decision.done_reason, decision.blocked = "no reachable frontier", True
    return decision


def visible_unknown_area(cells: np.ndarray, navigator: Navigator, positions_xy: np.ndarray, headings: np.ndarray,
                         camera: ViewCameraConfig, ray_step_rad: float) -> np.ndarray:
    """Unknown floor area (P, H) in m² seen from each position (P, 2) at each heading (H,) (rad).

    2D rays every ``ray_step_rad`` out to the camera range, stopped by the first obstacle cell;
    space beyond the grid is unknown; each unknown sample counts r·dθ·dr.
    """
    positions_xy = np.asarray(positions_xy, dtype=np.float64).reshape(-1, 2)
    frame = navigator.frame
    angles = np.arange(0.0, 2 * math.pi, ray_step_rad)
    steps = (np.arange(int(camera.range_m / frame.resolution)) + 0.5) * frame.resolution
    directions = np.column_stack([np.cos(angles), np.sin(angles)])
    in_wedge = np.abs((angles[:, None] - headings[None, :] + math.pi) % (2 * math.pi) - math.pi) <= camera.half_hfov
    area = steps * ray_step_rad * frame.resolution
    gains = np.zeros((len(positions_xy), len(headings)))
    for start in range(0, len(positions_xy), 32):
        chunk = positions_xy[start:start + 32]
        samples = chunk[:, None, None, :] + directions[None, :, None, :] * steps[None, None, :, None]
        sample_cells = frame.to_cell(samples)
        inside = frame.contains(sample_cells)
        values = np.full(inside.shape, UNKNOWN, dtype=np.uint8)
        values[inside] = cells[sample_cells[inside][:, 0], sample_cells[inside][:, 1]]
        open_ray = np.cumsum(values == OBSTACLE, axis=2) == 0
        ray_gain = ((values == UNKNOWN) & open_ray) @ area
        gains[start:start + len(chunk)] = ray_gain @ in_wedge
    return gains


def reachable_lattice(navigator: Navigator, step_m: float) -> np.ndarray:
    """World positions (P, 2) of the reachable cells on a lattice of about ``step_m`` spacing."""
    stride = max(1, int(round(step_m / navigator.frame.resolution)))
    lattice = np.argwhere(navigator.reachable_cells())
    lattice = lattice[(lattice[:, 0] % stride == 0) & (lattice[:, 1] % stride == 0)]
    positions = navigator.frame.to_world(lattice)
    return positions[navigator.reachable(positions)]


def coverage_nbv(inputs: PlanningInput, config: NBVConfig) -> Decision:
    """The view revealing the most unknown floor per metre of travel (AsyncScan-style)."""
    navigator, settings = inputs.navigator, config.coverage
    positions = reachable_lattice(navigator, settings.position_step_m)
    if len(positions) == 0:
        return Decision(done_reason="no reachable view position", blocked=True)
    headings = np.arange(settings.headings) * (2 * math.pi / settings.headings)
    gains = visible_unknown_area(navigator.grid.cells, navigator, positions, headings, config.camera,
                                 math.radians(settings.ray_step_deg))
    focus = (positions[:, None, :] + config.viewpoint.circle_radius_m
             * np.stack([np.cos(headings), np.sin(headings)], axis=1)[None, :, :])
    gains[_looked_at(focus.reshape(-1, 2), inputs.looked_at, config.revisit_radius_m).reshape(gains.shape)] = 0.0
    travel = navigator.cost_at(positions)
    utility = gains / (travel[:, None] + settings.cost_offset_m)
    if gains.max() < settings.min_gain_m2:
        return Decision(done_reason="no unknown area left in view")
    best = np.argsort(-utility.ravel(), kind="stable")[:settings.max_candidates]
    decision = Decision()
    goals = []
    for flat in best:
        if gains.flat[flat] < settings.min_gain_m2:
            continue
        p, h = np.unravel_index(flat, gains.shape)
        decision.candidates.append(view_candidate(positions[p], headings[h], config.camera.pitch, 0.0, travel[p]))
        goals.append((positions[p], float(headings[h]), "coverage", focus[p, h]))
    decision.chosen, decision.goal = first_with_path(list(range(len(goals))), goals, navigator)
    if decision.goal is None:
        decision.done_reason, decision.blocked = "no reachable coverage view", True
    return decision


def random_nbv(inputs: PlanningInput, config: NBVConfig) -> Decision:
    """A random reachable view (uniform position on the reachable lattice, uniform heading)."""
    navigator, settings = inputs.navigator, config.random_baseline
    if not any(f.size_m >= config.frontier_baseline.min_size_m for f in inputs.frontiers):
        return Decision(done_reason="no frontier left")
    positions = reachable_lattice(navigator, config.coverage.position_step_m)
    if len(positions) == 0:
        return Decision(done_reason="no reachable view position", blocked=True)
    views_so_far = len(inputs.looked_at) + len(inputs.looked_around)
    rng = np.random.default_rng([settings.seed, views_so_far])
    picks = rng.choice(len(positions), size=min(settings.max_draws, len(positions)), replace=False)
    headings = rng.uniform(-math.pi, math.pi, len(picks))
    decision = Decision()
    goals = []
    for index, heading in zip(picks, headings, strict=True):
        xy = positions[index]
        decision.candidates.append(view_candidate(xy, heading, config.camera.pitch, 0.0, float(navigator.cost_at(xy)[0])))
        focus = xy + config.viewpoint.circle_radius_m * np.array([math.cos(heading), math.sin(heading)])
        goals.append((xy, float(heading), "random", focus))
    decision.chosen, decision.goal = first_with_path(list(range(len(goals))), goals, navigator)
    if decision.goal is None:
        decision.done_reason, decision.blocked = "no reachable random view", True
    return decision
