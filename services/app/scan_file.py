"""``recompose scan-file``: a recorded session through the whole pipeline, offline (docs/recordings.md).

The same stack as a scan, with a recording as the camera (services.capture.file_camera, on no
base) and the planner's ``recording`` method: the planner recomposes after every view but plans
none, each goal takes the recording's next view, and the scan ends with the recording. The frames
carry no masks, so the segmentation expert segments them. With a SceneSpec of the recorded room
the recomposition is scored as a demo's is (report.json); without one only its outputs are written.

A RealSense recording without odometry is tracked from its frames (its trajectory in
``tracked.tum``), in a world of its own: z up from the floor, the origin under the first camera.
Scoring it against a SceneSpec needs the true camera trajectory (``truth``, TUM): the room is put
into the tracked world by the first tracked frame's floor position and heading (the only place
the truth touches the result), and the trajectory errors are measured there. With odometry the
truth needs no alignment and scores the odometry and the localised poses as a demo's are.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import DeploymentConfig, TransportConfig
from common.geometry import yaw_matrix
from common.scene_spec import SceneSpec
from services.app.monitor import ScanProgress
from services.app.scan import ORACLE, TRUTH_LOG, merged, run_stack, score, service_specs
from services.capture.file_camera import FileCamera, FileCameraConfig, tracks_frames
from services.capture.recordings import RecordingError
from services.capture.recordings.trajectory import Trajectory, read_tum

TRACKED_TRAJECTORY = "tracked.tum"
"""The camera trajectory tracked from the frames, beside the outputs (TUM)."""


@dataclass
class ScanFileConfig:
    """One offline scan of a recording."""

    recording: Path
    """RealSense .bag/.db3, ScanNet .sens, or a session's recording.mcap."""
    out: Path = Path("out/scan-file")
    """Output directory."""
    odometry: Path | None = None
    """TUM trajectory of the camera (needed by a RealSense recording)."""
    scene: Path | None = None
    """SceneSpec of the recorded room: score the result against it into report.json."""
    truth: Path | None = None
    """True camera trajectory of the recording (TUM), for scoring only: the trajectory errors, and
    where a tracked recording's world lies in the SceneSpec's."""
    catalog: Path | None = None
    """Catalog root retrieval searches (default: the cache dir; built when missing)."""
    segmentation: str = "learned"
    """Preset of the segmentation expert (learned, classical)."""
    camera: FileCameraConfig = field(default_factory=FileCameraConfig)
    """How frames become views (its recording and odometry are set from the fields above)."""
    max_views: int = 1000
    """Stop after this many views even if the recording goes on."""
    listen: str | None = None
    """Endpoint the embedded router listens on (default: a free loopback port)."""
    timeout_s: float = 3600.0
    """Give up after this long."""
    workers: dict[str, int] = field(default_factory=lambda: {"segmentation": 1, "perception": 1, "retrieval": 1})
    """Expert worker processes per pool."""
    services: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Extra per-service config, merged over what the runner sets."""


def camera_config(config: ScanFileConfig) -> FileCameraConfig:
    """The file camera's config: the view grouping of ``config.camera`` on this recording (and the
    tracked trajectory into the outputs, when the poses are tracked)."""
    recording = str(Path(config.recording).resolve())
    odometry = str(Path(config.odometry).resolve()) if config.odometry else ""
    tracked = str((Path(config.out) / TRACKED_TRAJECTORY).resolve()) if tracks_frames(recording, odometry) else ""
    return FileCameraConfig(**{**config.camera.__dict__, "recording": recording, "odometry": odometry,
                               "trajectory_out": tracked})


def first_view_alignment(poses: Trajectory, truth: Trajectory, tolerance_s: float) -> tuple[float, np.ndarray]:
    """Yaw (rad) and shift (2,) that carry the first pose of ``poses`` onto the truth at its time,
    on the floor: the planar part of T_true @ inv(T_pose)."""
    T_true = truth.pose_at(float(poses.times_s[0]), tolerance_s)
    if T_true is None:
        raise RecordingError(f"the truth has no pose within {tolerance_s} s of the first tracked frame")
    T_align = T_true @ np.linalg.inv(poses.poses[0])
    return math.atan2(T_align[1, 0], T_align[0, 0]), T_align[:2, 3].copy()


def write_truth_log(path: Path, poses: Trajectory, truth: Trajectory, tolerance_s: float,
                    yaw: float = 0.0, shift: np.ndarray | None = None) -> int:
    """The scoring truth log (sim.trajectory_metrics.read_truth) of the poses the pipeline saw:
    each with the true pose at its time, carried into their world by the inverse of (``yaw``,
    ``shift``); returns how many poses had a true one."""
    T_align = np.eye(4)
    T_align[:3, :3] = yaw_matrix(yaw)
    T_align[:2, 3] = np.zeros(2) if shift is None else shift
    to_poses = np.linalg.inv(T_align)
    lines = []
    for time_s, pose in zip(poses.times_s, poses.poses, strict=True):
        T_true = truth.pose_at(float(time_s), tolerance_s)
        if T_true is not None:
            lines.append(json.dumps({"T_odom_cam": pose.ravel().tolist(), "T_true_cam": (to_poses @ T_true).ravel().tolist()}))
    path.write_text("".join(line + "\n" for line in lines))
    return len(lines)


def check_recording(camera: FileCameraConfig) -> None:
    """Open the recording as capture will and take its first view, so that a file that cannot be
    played (no poses, a foreign or damaged file) is a clear error before any service starts."""
    FileCamera(camera).close()


def deployment_for(config: ScanFileConfig, camera: FileCameraConfig, catalog_root: Path, out: Path) -> DeploymentConfig:
    """The deployment every service of this offline scan reads."""
    if config.segmentation == ORACLE:
        raise ValueError("a recording has no ground-truth masks: segmentation is learned or classical")
    services = {
        "capture": {"camera": "file", "base": "none", "checkpoint_dir": str(out / "state"),
                    "file": asdict(camera)},
        "fusion": {"checkpoint_dir": str(out / "state"),
                   "segmentation": {"enabled": True, "preset": config.segmentation}},
        "retrieval": {"catalog_dir": str(catalog_root)},
        "planner": {"method": "recording", "max_views": config.max_views, "catalog": str(catalog_root)},
        "recorder": {"out_dir": str(out), "catalog": str(catalog_root)},
    }
    scan = f"file-{Path(config.recording).stem}-{int(time.time() * 1000)}"
    return DeploymentConfig(robot="robot0", scan=scan, services=merged(services, config.services),
                            transport=TransportConfig())


def score_truth(out: Path, camera: FileCameraConfig, truth: Trajectory, spec: SceneSpec | None,
                report: dict[str, Any]) -> SceneSpec | None:
    """Write the scoring truth log of the poses the pipeline saw (the odometry sidecar, or the
    tracked trajectory with the truth aligned at its first frame, ``report["alignment"]``), and
    return ``spec`` in their world."""
    tolerance = camera.pose_tolerance_s
    if not camera.trajectory_out:
        write_truth_log(out / TRUTH_LOG, read_tum(camera.odometry), truth, tolerance)
        return spec
    poses = read_tum(camera.trajectory_out)
    yaw, shift = first_view_alignment(poses, truth, tolerance)
    report["alignment"] = {"yaw_deg": math.degrees(yaw), "shift_m": shift.tolist()}
    write_truth_log(out / TRUTH_LOG, poses, truth, tolerance, yaw, shift)
    # the inverse of the alignment, p -> R(-yaw) (p - shift), carries the room into the tracked world
    return spec.moved(-yaw, -yaw_matrix(-yaw)[:2, :2] @ shift) if spec is not None else None


def run_scan_file(config: ScanFileConfig, on_progress: Callable[[ScanProgress], None] | None = None) -> dict[str, Any]:
    """Scan the recording; returns the report (also ``out/report.json``, scored when a scene is given)."""
    from sim.catalog import open_catalog

    out = Path(config.out)
    camera = camera_config(config)
    truth = read_tum(config.truth) if config.truth else None
    if truth is not None and not (config.odometry or camera.trajectory_out):
        raise RecordingError("--truth scores poses from --odometry or tracked ones; this recording carries its own")
    out.mkdir(parents=True, exist_ok=True)
    check_recording(camera)
    spec = SceneSpec.load(config.scene) if config.scene else None
    catalog = open_catalog(config.catalog)
    deployment = deployment_for(config, camera, catalog.root, out)
    started = time.monotonic()
    progress = run_stack(deployment, service_specs(config.segmentation, config.workers), out, listen=config.listen,
                         timeout_s=config.timeout_s, on_progress=on_progress)
    wall_s = time.monotonic() - started
    report: dict[str, Any] = {"method": "recording", "recording": str(config.recording), "scan": deployment.scan,
                              "segmentation": config.segmentation,
                              "poses": "tracked" if camera.trajectory_out else "odometry" if config.odometry else "recording"}
    (out / TRUTH_LOG).unlink(missing_ok=True)
    if truth is not None:
        spec = score_truth(out, camera, truth, spec, report)
    if spec is not None:
        report.update(scene=spec.name, **score(spec, catalog, out, progress, wall_s))
    else:
        report.update(views=len(progress.views), wall_s=wall_s,
                      done_reason=progress.done.reason if progress.done else "")
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return report
