"""``recompose bench localisation``: the cost and accuracy of correcting odometry's drift (docs/localisation.md).

Setting: the fusion benchmark's speed room (``services.app.bench.fusion``), the simulated base with
its default drifting odometry (sim.odometry, seed 0), raycast renderer at 640x480. The base drives
a fixed tour through the room's free positions on a 1.5 m grid (nearest reachable first), turning
by 90° at each, with a frame every 0.4 m on the way and at the stop, as capture does; every frame goes through fusion
(:class:`services.fusion.scene.SceneFusion`: registration, then integration) in one thread, and
each goal is turned into the odometry frame with fusion's latest correction, as capture does. No
planner, no experts, no bus: the loop the localisation closes, and nothing else.

- ``registration_ms_per_frame``: mean time of fusion's registration stage per frame;
  ``registration_ms_per_view``: the same summed over each view's frames, mean over views.
- ``ate_m`` / ``ate_odometry_m``: RMS error of the view cameras' positions as fused / by raw
  odometry against the truth; ``are_deg`` / ``are_odometry_deg``: the rotation counterparts;
  ``accepted``: the fraction of frames whose registration was accepted.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np

from common.geometry import rotation_angle_deg
from common.map_frame import MapFrame
from common.messages import RGBDFrame

SPACING_M = 1.5
"""Grid of the tour's stops, metres."""
STEP_M = 0.4
"""A frame every this many metres on the way (capture's default)."""


def tour(free_space, start: np.ndarray, spacing_m: float) -> list[np.ndarray]:
    """Free grid positions (2,) of the room, each the nearest not yet visited that a straight drive
    from the last reaches without a collision (sim.robot.RobotFreeSpace), else the nearest (the
    drive then stops short at the obstacle, and the tour goes on from there), from ``start``."""
    x0, y0, x1, y1 = free_space.region.bounds
    grid = np.array([[x, y] for x in np.arange(x0 + 0.5, x1, spacing_m) for y in np.arange(y0 + 0.5, y1, spacing_m)])
    todo = list(grid[free_space.is_free(grid)])
    stops, here = [], np.asarray(start, dtype=np.float64)
    while todo:
        order = np.argsort([np.linalg.norm(p - here) for p in todo])
        reachable = [i for i in order if free_space.is_free(here + np.outer(np.linspace(0, 1, 50), todo[i] - here)).all()]
        here = todo.pop(reachable[0] if reachable else order[0])
        stops.append(here)
    return stops


def run(quick: bool = False) -> dict[str, float | int | str]:
    """The figures above (quick: the first 4 stops)."""
    from services.app.bench.fusion import SPEED_ROOM_OBJECTS, _room
    from services.capture.backends import SimBackend, SimBackendConfig
    from services.capture.service import resample_path
    from services.fusion.intake import FrameRejected
    from services.fusion.scene import FusionConfig, SceneFusion
    from sim.catalog import ensure_catalog

    catalog = ensure_catalog(progress=False)
    _, spec = _room(catalog, lambda s: len(s.objects) == SPEED_ROOM_OBJECTS)
    fusion = SceneFusion(FusionConfig(checkpoint=False))
    view_seconds, fused, odometry, frames = [], [], [], 0
    with tempfile.TemporaryDirectory(prefix="recompose-bench-localisation-") as tmp:
        scene = Path(tmp) / "room.json"
        spec.save(scene)
        backend = SimBackend(SimBackendConfig(scene=str(scene), catalog=str(catalog.root), renderer="raycast"))
        try:
            start = np.array([backend.simulator.robot_pose.x, backend.simulator.robot_pose.y])
            stops = tour(backend.simulator.free_space, start, SPACING_M)[: 4 if quick else None]
            for stop in stops:
                frame_map = MapFrame(fusion.localiser.T_map_odom)
                path = frame_map.path_to_odom(stop[None])
                start = np.array([backend.pose.x, backend.pose.y])
                before, integrated = fusion.stage_seconds["localise"], frames
                chunks = resample_path(path, start, STEP_M)
                for index, chunk in enumerate(chunks):
                    heading = backend.pose.yaw + (math.pi / 2 if index == len(chunks) - 1 else 0.0)
                    reached = backend.move(chunk, heading if index == len(chunks) - 1 else None, None).reached
                    captured = backend.capture()
                    height, width = captured.depth.shape
                    message = RGBDFrame(K=captured.K, width=width, height=height,
                                        T_world_cam=MapFrame(fusion.localiser.T_map_odom).camera_to_map(captured.T_odom_cam),
                                        T_odom_cam=captured.T_odom_cam, color=captured.color, depth=captured.depth,
                                        depth_scale=captured.depth_scale)
                    try:
                        fusion.integrate(message)
                    except FrameRejected:
                        continue
                    frames += 1
                    if not reached:
                        break
                if frames == integrated:
                    continue  # nothing captured at this stop
                view_seconds.append(fusion.stage_seconds["localise"] - before)
                last = fusion.localiser.last
                fused.append((last.T_map_cam, backend.simulator.camera_pose))
                odometry.append((last.T_odom_cam, backend.simulator.camera_pose))
        finally:
            backend.close()

    def rms_position(pairs) -> float:
        return float(np.sqrt(np.mean([np.sum((a[:3, 3] - b[:3, 3]) ** 2) for a, b in pairs])))

    def rms_rotation(pairs) -> float:
        return float(np.sqrt(np.mean([rotation_angle_deg(a, b) ** 2 for a, b in pairs])))

    accepted = fusion.localiser.accepted_frames
    return {"registration_ms_per_frame": round(1e3 * fusion.stage_seconds["localise"] / max(frames, 1), 1),
            "registration_ms_per_view": round(1e3 * float(np.mean(view_seconds)), 1),
            "ate_m": round(rms_position(fused), 4), "ate_odometry_m": round(rms_position(odometry), 4),
            "are_deg": round(rms_rotation(fused), 3), "are_odometry_deg": round(rms_rotation(odometry), 3),
            "accepted": round(accepted / max(frames, 1), 3), "frames": frames, "views": len(view_seconds),
            "load_average": round(os.getloadavg()[0], 2)}
