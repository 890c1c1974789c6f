"""The top-down picture of a scan (``topdown.png``): grid, layout, path, views, objects.

Drawn with matplotlib's Agg backend from the last SceneState (occupancy grid: unknown grey, free
white, obstacles dark), the final recomposition (floor polygon, walls, each object's box footprint
labelled with its category and id, coloured as in ``scene.glb``), the goals' planned paths and
every view's camera frustum (its horizontal field of view as a wedge, first view in blue).
"""

from __future__ import annotations

import io
import math

import numpy as np

from common.messages import FREE, OBSTACLE, NavGoal, OccupancyGrid, Recomposition, ViewDone
from services.recorder.exports import category_colour

FRUSTUM_M = 0.6
"""Drawn length of a view's frustum, metres."""


def _camera_heading(view: ViewDone) -> float:
    forward = np.asarray(view.T_world_cam)[:3, 2]
    if np.hypot(forward[0], forward[1]) < 1e-6:
        return float(view.pose.yaw)
    return math.atan2(forward[1], forward[0])


def topdown_png(grid: OccupancyGrid | None, recomposition: Recomposition | None, goals: list[NavGoal],
                views: list[ViewDone], half_hfov: float = math.atan2(320, 615)) -> bytes:
    """PNG bytes of the scan seen from above."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot
    from matplotlib.patches import Polygon as PolygonPatch

    figure, axes = pyplot.subplots(figsize=(8, 8), dpi=120)
    if grid is not None and grid.cells.size:
        shade = np.full(grid.cells.shape, 0.75)
        shade[grid.cells == FREE] = 1.0
        shade[grid.cells == OBSTACLE] = 0.25
        height, width = grid.cells.shape
        left, bottom = grid.origin
        axes.imshow(shade, cmap="gray", vmin=0, vmax=1, origin="lower", interpolation="nearest",
                    extent=(left, left + width * grid.resolution, bottom, bottom + height * grid.resolution))
    if recomposition is not None:
        floor = np.asarray(recomposition.layout.floor)
        if len(floor) >= 3:
            axes.add_patch(PolygonPatch(floor, closed=True, fill=False, edgecolor="tab:green", linewidth=1.2,
                                        linestyle="--", label="floor"))
        for wall in recomposition.layout.walls:
            axes.plot([wall.p0[0], wall.p1[0]], [wall.p0[1], wall.p1[1]], color="tab:brown", linewidth=3)
        for placed in recomposition.objects:
            colour = category_colour(placed.category) / 255.0
            footprint = placed.obb.corners()[:4, :2]
            axes.add_patch(PolygonPatch(footprint, closed=True, facecolor=(*colour[:3], 0.35), edgecolor=colour[:3]))
            axes.text(*footprint.mean(axis=0), f"{placed.category}\n#{placed.id}", fontsize=6, ha="center",
                      va="center")
    for goal in goals:
        if len(goal.path) > 1:
            axes.plot(goal.path[:, 0], goal.path[:, 1], color="tab:red", linewidth=1.0)
    for index, view in enumerate(views):
        x, y = view.pose.x, view.pose.y
        heading = _camera_heading(view)
        wedge = np.array([[x, y], [x + FRUSTUM_M * math.cos(heading - half_hfov), y + FRUSTUM_M * math.sin(heading - half_hfov)],
                          [x + FRUSTUM_M * math.cos(heading + half_hfov), y + FRUSTUM_M * math.sin(heading + half_hfov)]])
        colour = "tab:blue" if index == 0 else "tab:orange"
        axes.add_patch(PolygonPatch(wedge, closed=True, facecolor=colour, alpha=0.35, edgecolor=colour))
        axes.plot(x, y, "o", color=colour, markersize=3)
    axes.autoscale_view()
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_title(f"{len(views)} views, {len(recomposition.objects) if recomposition else 0} objects")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    pyplot.close(figure)
    return buffer.getvalue()
