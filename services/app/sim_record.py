"""``recompose sim record``: a demo scan of a simulated room, written as a real RealSense recording.

The frames of an ``ours`` scan (``recompose demo``) of the room — at each view and on the way —
as a RealSense recording made by pyrealsense2's own software device and recorder (a rosbag2
``.db3``, what pyrealsense2 2.59 writes) at 30 fps, with the camera's poses by the base's
odometry (``T_odom_cam``, drifting like a real base's) in a TUM sidecar, and their true poses in a
second one (``.truth.tum``: for scoring, ``scan-file --truth``). It is the fixture generator for the
recording paths, and a way to try ``scan-file`` without hardware:
``recompose scan-file session.db3 --odometry session.tum``.

With a :class:`Sweep` the recording is a hand-held video instead: the camera is rendered afresh
every few centimetres and degrees along the scan's true camera path (from frame to frame, position
heading and tilt interpolated linearly, as the robot turns and tilts its camera), as a continuous
recording has it, which is what
tracking a recording by its RGB-D frames alone needs (``scan-file`` without ``--odometry``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from common.geometry import camera_heading, camera_pose, wrap_angle
from common.scene_spec import SceneSpec
from services.app.monitor import ScanProgress
from services.app.scan import TRUTH_LOG, DemoConfig, run_demo
from services.capture.recordings import RecordedFrame
from services.capture.recordings.session import SessionRecording
from services.capture.recordings.trajectory import write_tum
from sim.trajectory_metrics import logged_index, read_truth

FPS = 30
"""Frame rate of the written recording."""


@dataclass
class Sweep:
    """A hand-held video along the scan's camera path instead of the scan's own frames."""

    step_m: float = 0.1
    """At most this far between consecutive frames, metres..."""
    step_deg: float = 5.0
    """... and at most this turn, degrees."""

    def __post_init__(self) -> None:
        if self.step_m <= 0 or self.step_deg <= 0:
            raise ValueError(f"sweep steps must be > 0, got {self.step_m} m and {self.step_deg}°")


@dataclass
class Recorded:
    """What ``sim record`` wrote."""

    recording: Path
    odometry: Path
    truth: Path
    """The true camera pose of every frame (TUM; for scoring only)."""
    frames: int
    demo: dict[str, Any]
    """The demo scan's report (its metrics are what scan-file should come close to)."""


def odometry_path(recording: Path) -> Path:
    """Where the sidecar goes by default: beside the recording, ``.tum`` for its suffix."""
    return Path(recording).with_suffix(".tum")


def truth_path(recording: Path) -> Path:
    """Where the true poses go: beside the recording, ``.truth.tum``."""
    return Path(recording).with_suffix(".truth.tum")


def true_poses_of(truth: list[tuple[np.ndarray, np.ndarray]], odometry_poses: np.ndarray) -> np.ndarray:
    """The true camera poses (N, 4, 4) logged with ``odometry_poses`` (N, 4, 4) (ValueError for a
    frame the truth log lacks)."""
    logged = np.array([entry[0] for entry in truth]).reshape(-1, 4, 4)
    indices = [logged_index(logged, pose) for pose in odometry_poses]
    if None in indices:
        raise ValueError("a recorded frame has no entry in the truth log")
    return np.array([truth[i][1] for i in indices]).reshape(-1, 4, 4)


def sweep_fractions(poses: np.ndarray, sweep: Sweep) -> list[tuple[int, float]]:
    """(segment i, fraction f) of every sweep frame along ``poses`` (N, 4, 4): frame i to i + 1
    split into equal steps of at most ``step_m`` of travel and ``step_deg`` of turn and of tilt
    (as :func:`interpolate` moves the camera); the last pose closes it."""
    headings = np.degrees([camera_heading(pose) for pose in poses]).reshape(-1, 2)
    fractions = []
    for i in range(len(poses) - 1):
        travel = np.linalg.norm(poses[i + 1][:3, 3] - poses[i][:3, 3])
        turn = max(abs(float(wrap_angle(np.radians(headings[i + 1, 0] - headings[i, 0])))) * 180 / np.pi,
                   abs(headings[i + 1, 1] - headings[i, 1]))
        steps = max(1, int(np.ceil(max(travel / sweep.step_m, turn / sweep.step_deg) - 1e-9)))
        fractions += [(i, k / steps) for k in range(steps)]
    return [*fractions, (len(poses) - 1, 0.0)] if len(poses) else []


def interpolate(poses: np.ndarray, fractions: list[tuple[int, float]]) -> np.ndarray:
    """Camera poses (M, 4, 4) at ``fractions`` of ``poses`` (N, 4, 4), as the robot moves its
    camera: position, heading and tilt each interpolated linearly (the heading the short way
    round), never rolling."""
    headings = np.array([camera_heading(pose) for pose in poses]).reshape(-1, 2)
    out = np.empty((len(fractions), 4, 4))
    for row, (i, f) in enumerate(fractions):
        j = min(i + 1, len(poses) - 1)
        turn = float(wrap_angle(headings[j, 0] - headings[i, 0]))
        out[row] = camera_pose((1 - f) * poses[i][:3, 3] + f * poses[j][:3, 3], headings[i, 0] + f * turn,
                               (1 - f) * headings[i, 1] + f * headings[j, 1])
    return out


def swept_frames(demo: DemoConfig, odometry: np.ndarray, truth: np.ndarray,
                 sweep: Sweep) -> tuple[np.ndarray, np.ndarray, Iterator[RecordedFrame]]:
    """The sweep along the scan's frames (odometry and true poses (N, 4, 4) each): its odometry
    and true poses, and its frames rendered at the true ones (lazily, with the demo's renderer)."""
    from sim.catalog import open_catalog
    from sim.simulator import SimConfig, Simulator

    fractions = sweep_fractions(truth, sweep)
    true_poses, odometry_poses = interpolate(truth, fractions), interpolate(odometry, fractions)
    spec = SceneSpec.load(Path(demo.out) / "scene_spec.json")

    def frames() -> Iterator[RecordedFrame]:
        with Simulator(spec, open_catalog(demo.catalog), SimConfig(renderer=demo.renderer)) as simulator:
            simulator.reset(demo.seed)
            for T_true_cam in true_poses:
                view, depth = simulator.render_rgbd(T_true_cam)
                yield RecordedFrame(color=view.color, depth=depth, depth_scale=simulator.config.depth_scale,
                                    K=simulator.K, timestamp_s=0.0)

    return odometry_poses, true_poses, frames()


def record_session(demo: DemoConfig, recording: Path, odometry: Path | None = None,
                   progress: Callable[[ScanProgress], None] | None = None, sweep: Sweep | None = None) -> Recorded:
    """Scan the room with ``demo`` (its outputs in ``demo.out``; ``progress`` sees the scan), then
    write its frames (or a ``sweep`` along them) to ``recording``, their odometry poses to
    ``odometry`` (default: beside it, .tum) and their true poses beside it (.truth.tum)."""
    from services.capture.realsense import write_realsense_recording

    recording = Path(recording)
    if recording.suffix != ".db3":
        raise ValueError(f"{recording}: pyrealsense2's recorder writes rosbag2 .db3 files; name the output *.db3")
    odometry = Path(odometry) if odometry else odometry_path(recording)
    report = run_demo(demo, on_progress=progress)
    truth_log = read_truth(Path(demo.out) / TRUTH_LOG)
    scanned = list(SessionRecording(Path(demo.out) / "recording.mcap").frames())
    odometry_poses = np.array([frame.T_world_cam for frame in scanned])
    true_poses = true_poses_of(truth_log, odometry_poses)
    if sweep is None:
        frames = (replace(frame, T_world_cam=None) for frame in scanned)
    else:
        odometry_poses, true_poses, frames = swept_frames(demo, odometry_poses, true_poses, sweep)
    times = np.arange(len(true_poses)) / FPS
    recording.parent.mkdir(parents=True, exist_ok=True)
    written = write_realsense_recording(
        recording, (replace(frame, timestamp_s=t) for frame, t in zip(frames, times, strict=False)), fps=FPS)
    write_tum(odometry, times, odometry_poses)
    write_tum(truth_path(recording), times, true_poses)
    return Recorded(recording=recording, odometry=odometry, truth=truth_path(recording), frames=written,
                    demo=report)
