"""``recompose bench robot``: recordings played through capture into fusion (docs/recordings.md).

Setting: the fusion benchmark's speed room (``services.app.bench.fusion``: 640x480 frames of the
raycast renderer, 8 headings per free position), its frames without masks written once as a
RealSense recording (pyrealsense2's software device and recorder, rosbag2 ``.db3``) with a TUM
sidecar of their poses, and once as a ScanNet ``.sens``.

- ``playback_fps``: frames per second from the ``.db3`` through the real ``rs.pipeline`` (as fast
  as consumed), the capture rig (services.capture.rig: file camera, no base, every frame a view),
  the RGBDFrame a capture service publishes (encoded, then decoded as fusion receives it) into
  fusion's integration (back-projection, occupancy grid), one thread; the frames carry no masks,
  so this is fusion's geometry, the segmentation expert's own rate is ``bench segmentation``'s.
- ``playback_only_fps``: the same playback and rig without fusion (what capture alone costs).
- ``sens_read_fps``: frames per second read from the ``.sens`` (JPEG colour, zlib depth).
- ``recording_write_fps``: frames per second written by the RealSense recorder; ``recording_mb``
  is its file size per 100 frames, 10^6 bytes.
- ``control_hz``, ``goal_error_m``, ``goal_error_absolute_m``, ``watchdog_stop_ms``: the ``ros2``
  base driving the fake ROS 2 base process over a loopback Zenoh router
  (services.capture.ros2.bench): its command rate, the true distance to each goal from where its
  move truly began, the same with the drift of the earlier moves added up, and how long the base
  moves on after its controller is SIGKILLed (its cmd_vel timeout).
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from services.capture.recordings import RecordedFrame

FPS = 30
"""Clock of the written recordings."""


def room_frames(count: int) -> list[RecordedFrame]:
    """``count`` frames of the fusion benchmark's speed room, on a 30 fps clock, poses kept."""
    from services.app.bench.fusion import SPEED_ROOM_OBJECTS, SPEED_SPACING_M, _room, _views
    from sim.catalog import ensure_catalog
    from sim.simulator import SimConfig, Simulator

    catalog = ensure_catalog(progress=False)
    _, spec = _room(catalog, lambda s: len(s.objects) == SPEED_ROOM_OBJECTS)
    frames: list[RecordedFrame] = []
    with Simulator(spec, catalog, SimConfig(renderer="raycast")) as sim:
        for _, messages in _views(sim, SPEED_SPACING_M):
            for message in messages:
                frames.append(RecordedFrame(color=message.color, depth=message.depth, depth_scale=message.depth_scale,
                                            K=message.K, timestamp_s=len(frames) / FPS, T_world_cam=message.T_world_cam))
            if len(frames) >= count:
                break
    return frames[:count]


def _played(recording: Path, odometry: Path, fuse: bool) -> tuple[int, float]:
    """Frames played and seconds taken, through the rig (and fusion when ``fuse``)."""
    from common.codec import decode, encode
    from common.messages import RGBDFrame
    from services.capture.file_camera import FileCamera, FileCameraConfig
    from services.capture.rig import HandHeld, Rig
    from services.fusion.scene import FusionConfig, SceneFusion

    fusion = SceneFusion(FusionConfig(checkpoint=False)) if fuse else None
    started = time.perf_counter()
    rig = Rig(FileCamera(FileCameraConfig(recording=str(recording), odometry=str(odometry), view_translation_m=0.0,
                                          view_rotation_deg=0.0)), HandHeld(), None)
    count = 0
    try:
        while not rig.exhausted:
            frame = rig.capture()
            height, width = frame.depth.shape
            payload = encode(RGBDFrame(K=frame.K, width=width, height=height, T_world_cam=frame.T_odom_cam,
                                       T_odom_cam=frame.T_odom_cam, color=frame.color, depth=frame.depth,
                                       depth_scale=frame.depth_scale))
            if fusion is not None:
                fusion.integrate(decode(payload, RGBDFrame))
            count += 1
    finally:
        rig.close()
    return count, time.perf_counter() - started


def run(quick: bool = False) -> dict[str, float | int | str]:
    """The figures above, on 48 frames (quick: 16)."""
    from services.capture.realsense import write_realsense_recording
    from services.capture.recordings.scannet import SensRecording, write_sens
    from services.capture.recordings.trajectory import write_tum

    frames = room_frames(16 if quick else 48)
    with tempfile.TemporaryDirectory(prefix="recompose-bench-robot-") as tmp:
        recording, odometry, sens = Path(tmp) / "room.db3", Path(tmp) / "room.tum", Path(tmp) / "room.sens"
        write_tum(odometry, np.array([f.timestamp_s for f in frames]), np.array([f.T_world_cam for f in frames]))
        started = time.perf_counter()
        write_realsense_recording(recording, [replace(f, T_world_cam=None) for f in frames], fps=FPS)
        write_s = time.perf_counter() - started
        size = recording.stat().st_size
        _played(recording, odometry, fuse=True)  # warm-up: first imports, allocations
        fused, fused_s = _played(recording, odometry, fuse=True)
        played, played_s = _played(recording, odometry, fuse=False)
        write_sens(sens, frames)
        started = time.perf_counter()
        with SensRecording(sens) as scan:
            read = sum(1 for _ in scan.frames())
        sens_s = time.perf_counter() - started
    if fused != len(frames) or played != len(frames) or read != len(frames):
        raise RuntimeError(f"wrote {len(frames)} frames, played {fused}/{played}, read {read} from the .sens")
    from services.capture.ros2.bench import base_figures

    return {"playback_fps": round(fused / fused_s, 1), "playback_only_fps": round(played / played_s, 1),
            **base_figures(quick), "sens_read_fps": round(read / sens_s, 1), "recording_write_fps": round(len(frames) / write_s, 1),
            "recording_mb": round(size / 1e6 * 100 / len(frames), 1), "frames": len(frames),
            "frame_size": f"{frames[0].depth.shape[1]}x{frames[0].depth.shape[0]}",
            "load_average": round(os.getloadavg()[0], 2)}
