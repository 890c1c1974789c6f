"""``recompose sim record``: a demo scan of a simulated room, written as a real RealSense recording.

The frames of an ``ours`` scan (``recompose demo``) of the room — at each view and on the way —
as a RealSense recording made by pyrealsense2's own software device and recorder (a rosbag2
``.db3``, what pyrealsense2 2.59 writes) at 30 fps, with the camera's poses by the base's
odometry (``T_odom_cam``, drifting like a real base's) in a TUM sidecar. It is the fixture generator for the recording paths, and a way to try ``scan-file``
without hardware: ``recompose scan-file session.db3 --odometry session.tum``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from services.app.monitor import ScanProgress
from services.app.scan import DemoConfig, run_demo
from services.capture.recordings.session import SessionRecording
from services.capture.recordings.trajectory import write_tum

FPS = 30
"""Frame rate of the written recording."""


@dataclass
class Recorded:
    """What ``sim record`` wrote."""

    recording: Path
    odometry: Path
    frames: int
    demo: dict[str, Any]
    """The demo scan's report (its metrics are what scan-file should come close to)."""


def odometry_path(recording: Path) -> Path:
    """Where the sidecar goes by default: beside the recording, ``.tum`` for its suffix."""
    return Path(recording).with_suffix(".tum")


def record_session(demo: DemoConfig, recording: Path, odometry: Path | None = None,
                   progress: Callable[[ScanProgress], None] | None = None) -> Recorded:
    """Scan the room with ``demo`` (its outputs in ``demo.out``; ``progress`` sees the scan), then
    write its frames to ``recording`` and their poses to ``odometry`` (default: beside it, .tum)."""
    from services.capture.realsense import write_realsense_recording

    recording = Path(recording)
    if recording.suffix != ".db3":
        raise ValueError(f"{recording}: pyrealsense2's recorder writes rosbag2 .db3 files; name the output *.db3")
    odometry = Path(odometry) if odometry else odometry_path(recording)
    report = run_demo(demo, on_progress=progress)
    times, poses = [], []

    def frames():
        for index, frame in enumerate(SessionRecording(Path(demo.out) / "recording.mcap").frames()):
            times.append(index / FPS)
            poses.append(frame.T_world_cam)
            yield replace(frame, timestamp_s=times[-1], T_world_cam=None)

    recording.parent.mkdir(parents=True, exist_ok=True)
    write_realsense_recording(recording, frames(), fps=FPS)
    write_tum(odometry, np.array(times), np.array(poses))
    return Recorded(recording=recording, odometry=odometry, frames=len(times), demo=report)
