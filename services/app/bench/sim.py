"""``recompose bench sim``: catalog build time and size, renderer and frame rates (issue 3).

Setting: the procedural catalog is built from scratch into a temporary directory (timed); the
first generated test-split room with 15 objects is loaded into a :class:`sim.simulator.Simulator`
at 640x480 (D435i intrinsics); the camera is put at the same random free robot poses for every
renderer. ``render_fps_*`` time the renderers alone — pybullet's TinyRenderer (RGB + depth +
segmentation) and Open3D raycasting (depth + instance ids, the training-data path; ``_shaded``
with its category colour) — and ``frame_fps_*`` time :meth:`Simulator.render` whole (render,
Handa depth noise, visible-fraction raycasts and the segmentation error model).
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import shapely

from common.messages import RobotPose
from sim.catalog import build_catalog
from sim.robot import robot_camera_pose
from sim.rooms import generate_room
from sim.simulator import SimConfig, Simulator

ROOM_OBJECTS = 15
"""Objects in the benchmark room."""
MAX_ROOM_SEEDS = 100
"""Seeds tried to find a room with ROOM_OBJECTS objects."""


def _rate_hz(render: Callable[[Any], object], poses: list) -> float:
    """Frames per second of ``render`` over ``poses`` (after one untimed warm-up frame)."""
    render(poses[0])
    start = time.perf_counter()
    for pose in poses:
        render(pose)
    return len(poses) / (time.perf_counter() - start)


def _free_poses(sim: Simulator, count: int, rng: np.random.Generator) -> list[RobotPose]:
    """``count`` random robot poses in the room's free space, random headings."""
    region = sim.free_space.region
    x0, y0, x1, y1 = region.bounds
    poses: list[RobotPose] = []
    while len(poses) < count:
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if shapely.contains_xy(region, x, y):
            poses.append(RobotPose(x=float(x), y=float(y), yaw=float(rng.uniform(-math.pi, math.pi))))
    return poses


def run(quick: bool = False) -> dict[str, float | int | str]:
    """Build the catalog, render a 15-object room with both renderers, return the figures."""
    n_frames = 5 if quick else 30
    with tempfile.TemporaryDirectory(prefix="recompose-bench-catalog-") as root:
        start = time.perf_counter()
        catalog = build_catalog(root, progress=False)
        build_s = time.perf_counter() - start
        seed, spec = next(((seed, room) for seed in range(MAX_ROOM_SEEDS)
                           if len((room := generate_room(seed, catalog)).objects) == ROOM_OBJECTS), (None, None))
        if spec is None:
            raise RuntimeError(f"no room with {ROOM_OBJECTS} objects among seeds 0..{MAX_ROOM_SEEDS - 1}")
        figures: dict[str, float | int | str] = {
            "catalog_models": len(catalog.models), "catalog_categories": len(catalog.categories),
            "catalog_build_s": round(build_s, 3), "room_seed": seed, "room_objects": len(spec.objects)}
        for renderer in ("pybullet", "raycast"):
            config = SimConfig(renderer=renderer)
            with Simulator(spec, catalog, config) as sim:
                robot_poses = _free_poses(sim, n_frames, np.random.default_rng(0))
                cameras = [robot_camera_pose(p, sim.camera_pitch, config.robot) for p in robot_poses]
                if renderer == "pybullet":
                    figures["room_triangles"] = sum(len(obj.mesh.faces) for obj in sim.world.objects)
                    figures["render_fps_pybullet"] = _rate_hz(sim.render_view, cameras)
                else:
                    figures["render_fps_raycast"] = _rate_hz(sim.render_depth_ids, cameras)
                    figures["render_fps_raycast_shaded"] = _rate_hz(sim.render_view, cameras)
                figures[f"frame_fps_{renderer}"] = _rate_hz(
                    lambda pose, sim=sim: (sim.set_robot_pose(pose), sim.render()), robot_poses)
    figures.update(width=config.camera.width, height=config.camera.height, frames=n_frames)
    return {key: round(value, 2) if isinstance(value, float) else value for key, value in figures.items()}
