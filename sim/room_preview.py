"""Top-down picture of a SceneSpec: floor, walls, labelled object footprints with their fronts, robot start.

For ``recompose scene generate --preview``: a person checks at a glance that a
room is arranged the way rooms are. Footprints are the objects' oriented boxes projected on the
floor (objects standing on others dashed, on top), an arrow shows each front (canonical -y),
the disc and arrow the robot's start pose. matplotlib with the Agg backend, no display needed.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402

from common.geometry import quat_to_matrix  # noqa: E402
from common.obb import obb_corners  # noqa: E402
from common.scene_spec import SceneSpec  # noqa: E402
from sim.model_geometry import ModelGeometry  # noqa: E402

ROBOT_RADIUS_M = 0.25
"""Drawn radius of the robot's disc (issue 3: a 0.25 m disc robot)."""


def object_footprints(spec: SceneSpec, geometry: ModelGeometry) -> list[np.ndarray]:
    """Each object's footprint (4, 2): its oriented box's bottom face, counter-clockwise."""
    footprints = []
    for obj in spec.objects:
        extents = geometry.extents(cad_id=obj.cad_id, mesh=obj.mesh) * obj.scale
        corners = obb_corners(obj.translation, quat_to_matrix(obj.rotation), extents)
        footprints.append(corners[:4, :2])
    return footprints


def draw_scene_preview(spec: SceneSpec, geometry: ModelGeometry, path: str | Path, dpi: int = 110) -> None:
    """Write the top-down picture of ``spec`` to ``path`` (PNG)."""
    floor = np.asarray(spec.floor)
    span = floor.max(axis=0) - floor.min(axis=0)
    figure, axes = plt.subplots(figsize=(2.0 + span[0] * 1.3, 1.2 + span[1] * 1.3))
    axes.add_patch(PolygonPatch(floor, closed=True, facecolor="#f2efe8", edgecolor="black", linewidth=3))
    colours = plt.get_cmap("tab20")
    categories = sorted({o.category for o in spec.objects})
    for obj, footprint in zip(spec.objects, object_footprints(spec, geometry), strict=True):
        on_top = obj.parent != "floor"
        colour = colours(categories.index(obj.category) % 20)
        axes.add_patch(PolygonPatch(footprint, closed=True, facecolor=colour, alpha=0.55 if on_top else 0.8,
                                    edgecolor="black", linestyle="--" if on_top else "-", linewidth=0.8,
                                    zorder=3 if on_top else 2))
        centre = footprint.mean(axis=0)
        front = (footprint[0] + footprint[1]) / 2 - centre
        reach = np.linalg.norm(front)
        tip = centre + front * (reach + 0.15) / max(reach, 1e-9)
        axes.annotate("", xy=tip, xytext=centre, zorder=4,
                      arrowprops={"arrowstyle": "->", "color": "black", "linewidth": 0.9})
        axes.text(*(centre + (0.0, 0.08 if not on_top else -0.1)), obj.id, fontsize=6.5, ha="center",
                  va="center", zorder=5, bbox={"boxstyle": "round,pad=0.1", "facecolor": "white",
                                               "alpha": 0.7, "linewidth": 0})
    start = spec.robot_start
    axes.add_patch(Circle((start.x, start.y), ROBOT_RADIUS_M, facecolor="#2a7fff", alpha=0.6, zorder=6))
    axes.annotate("", xy=(start.x + 0.5 * np.cos(start.yaw), start.y + 0.5 * np.sin(start.yaw)),
                  xytext=(start.x, start.y), zorder=7,
                  arrowprops={"arrowstyle": "-|>", "color": "#0040a0", "linewidth": 1.5})
    axes.set_xlim(floor[:, 0].min() - 0.3, floor[:, 0].max() + 0.3)
    axes.set_ylim(floor[:, 1].min() - 0.3, floor[:, 1].max() + 0.3)
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    following = np.roll(floor, -1, axis=0)
    area = abs(np.sum(floor[:, 0] * following[:, 1] - floor[:, 1] * following[:, 0])) / 2
    axes.set_title(f"{spec.name}: {area:.1f} m², walls {spec.wall_height:.2f} m, {len(spec.objects)} objects "
                   "(dashed: on another object; arrows: fronts; blue: robot start)", fontsize=9)
    axes.grid(True, linewidth=0.3, alpha=0.5)
    figure.tight_layout()
    figure.savefig(path, dpi=dpi)
    plt.close(figure)
