"""``recompose bench fusion``: frame rate, per-view cost and memory of the fusion memory (issue 4).

Setting: the default CAD catalog (built into its cache if missing); test-split rooms scanned by
the simulator at 640x480 (D435i intrinsics, Handa depth noise, the segmentation error model,
raycast renderer) from free robot positions on a grid, 8 headings each, one view per position.

- ``fusion_fps``: the first room with 15 objects; every frame is pre-rendered and encoded as the
  RGBDFrame a capture service publishes, then decoded and integrated (back-projection,
  association and fusion, grid) in one timed pass, one process, one thread of Python; the
  per-stage means are ``decode_ms``, ``intake_ms``, ``objects_ms`` and ``grid_ms``.
  ``fusion_fps_cpu`` counts the process's CPU time instead of wall time (what the rate would be
  on an idle core; the machine is shared, ``load_average`` says how busy it was).
- ``view_finalize_ms``: mean time of the ViewDone work (object cleaning, merge/split, layout,
  building the SceneState) over that scan's views; ``layout_ms`` is the layout alone.
- ``state_mb``: the memory fusion holds (object clouds and grid layers, 10^6 bytes) after a full
  scan of the first room of 55-60 m²; ``state_message_mb`` is that SceneState on the wire;
  ``dense_state_mb`` is the memory with dense mode (a 2 cm TSDF as well) on the same frames, with
  every voxel block the TSDF's hash map has allocated (``dense_active_mb``: the blocks in use).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import shapely
from shapely.geometry import Polygon

from common.codec import decode, encode
from common.messages import RGBDFrame, RobotPose, ViewDone
from services.fusion.scene import FusionConfig, SceneFusion
from sim.rooms import generate_room
from sim.simulator import SimConfig, SimFrame, Simulator

HEADINGS = tuple(k * math.pi / 4 for k in range(8))
"""Headings of the frames of one view, radians."""
SPEED_ROOM_OBJECTS = 15
"""Objects in the frame-rate room."""
MEMORY_ROOM_AREA_M2 = (55.0, 60.0)
"""Floor area of the memory room, m²."""
SPEED_SPACING_M = 1.5
"""Spacing of the frame-rate scan's positions, metres (denser, for more frames)."""
MEMORY_SPACING_M = 2.0
"""Spacing of the memory scan's positions, metres (every wall within the depth range of one)."""
MAX_SEEDS = 200
"""Seeds searched for the rooms."""


def _message(frame: SimFrame) -> RGBDFrame:
    height, width = frame.depth.shape
    return RGBDFrame(K=frame.K, width=width, height=height, T_world_cam=frame.T_world_cam, color=frame.color,
                     depth=frame.depth, depth_scale=frame.depth_scale, instance_mask=frame.instance_mask,
                     labels=frame.labels)


def _views(sim: Simulator, spacing_m: float):
    """(robot pose, messages) of one view per free position on a ``spacing_m`` grid."""
    region = sim.free_space.region
    x0, y0, x1, y1 = region.bounds
    for x in np.arange(x0 + 0.5, x1, spacing_m):
        for y in np.arange(y0 + 0.5, y1, spacing_m):
            if not shapely.contains_xy(region, x, y):
                continue
            messages = []
            for yaw in HEADINGS:
                sim.set_robot_pose(RobotPose(x=float(x), y=float(y), yaw=yaw))
                messages.append(_message(sim.render()))
            yield RobotPose(x=float(x), y=float(y), yaw=HEADINGS[-1]), messages


def _room(catalog, accept) -> tuple[int, object]:
    for seed in range(MAX_SEEDS):
        spec = generate_room(seed, catalog)
        if accept(spec):
            return seed, spec
    raise RuntimeError(f"no matching room among seeds 0..{MAX_SEEDS - 1}")


def _speed(catalog, quick: bool) -> dict[str, float | int]:
    seed, spec = _room(catalog, lambda s: len(s.objects) == SPEED_ROOM_OBJECTS)
    with Simulator(spec, catalog, SimConfig(renderer="raycast")) as sim:
        views = list(_views(sim, SPEED_SPACING_M))
    if quick:
        views = views[:2]
    payloads = [[encode(message) for message in messages] for _, messages in views]
    fusion = SceneFusion(FusionConfig(checkpoint=False))
    decode_s = integrate_s = finalize_s = cpu_s = 0.0
    for iteration, ((pose, _), frames) in enumerate(zip(views, payloads, strict=True)):
        for payload in frames:
            cpu_started, started = time.process_time(), time.perf_counter()
            frame = decode(payload, RGBDFrame)
            decoded = time.perf_counter()
            fusion.integrate(frame)
            integrate_s += time.perf_counter() - decoded
            decode_s += decoded - started
            cpu_s += time.process_time() - cpu_started
        started = time.perf_counter()
        state = fusion.finish_view(ViewDone(iteration=iteration, pose=pose))
        finalize_s += time.perf_counter() - started
    n_frames, n_views = fusion.n_frames, len(views)
    stages = fusion.stage_seconds
    return {"fusion_fps": n_frames / (decode_s + integrate_s), "fusion_fps_cpu": n_frames / cpu_s,
            "load_average": os.getloadavg()[0], "frames": n_frames, "views": n_views,
            "decode_ms": 1e3 * decode_s / n_frames, "intake_ms": 1e3 * stages["intake"] / n_frames,
            "objects_ms": 1e3 * stages["objects"] / n_frames, "grid_ms": 1e3 * stages["grid"] / n_frames,
            "view_finalize_ms": 1e3 * finalize_s / n_views, "view_clean_ms": 1e3 * stages["clean"] / n_views,
            "layout_ms": 1e3 * stages["layout"] / n_views, "speed_room_seed": seed,
            "speed_room_objects": len(spec.objects), "speed_room_tracked": len(state.objects)}


def _memory(catalog, quick: bool) -> dict[str, float | int]:
    low, high = MEMORY_ROOM_AREA_M2
    seed, spec = _room(catalog, lambda s: low <= Polygon(s.floor).area <= high)
    sparse, dense = SceneFusion(FusionConfig(checkpoint=False)), SceneFusion(FusionConfig(dense=True, checkpoint=False))
    with Simulator(spec, catalog, SimConfig(renderer="raycast")) as sim:
        for iteration, (pose, messages) in enumerate(_views(sim, MEMORY_SPACING_M)):
            for message in messages:
                sparse.integrate(message)
                dense.integrate(message)
            view = ViewDone(iteration=iteration, pose=pose)
            state = sparse.finish_view(view)
            dense_state = dense.finish_view(view)
            if quick and iteration == 1:
                break
    return {"state_mb": state.bytes_held / 1e6, "state_message_mb": len(encode(state)) / 1e6,
            "dense_state_mb": dense_state.bytes_held / 1e6, "dense_blocks": dense.dense.active_blocks,
            "dense_active_mb": (dense_state.bytes_held - dense.dense.nbytes) / 1e6
            + dense.dense.active_blocks * dense.dense.block_bytes / 1e6,
            "dense_ms": 1e3 * dense.stage_seconds["dense"] / dense.n_frames,
            "memory_room_seed": seed, "memory_room_area_m2": Polygon(spec.floor).area,
            "memory_room_objects": len(spec.objects), "memory_scan_frames": sparse.n_frames,
            "memory_room_tracked": len(state.objects)}


def run(quick: bool = False) -> dict[str, float | int]:
    """Scan the two rooms and return the figures."""
    from sim.catalog import ensure_catalog

    catalog = ensure_catalog(progress=False)
    figures = {**_speed(catalog, quick), **_memory(catalog, quick), "width": 640, "height": 480}
    return {key: round(value, 3) if isinstance(value, float) else value for key, value in figures.items()}
