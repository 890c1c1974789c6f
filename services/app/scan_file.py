"""``recompose scan-file``: a recorded session through the whole pipeline, offline (docs/recordings.md).

The same stack as a scan, with a recording as the camera (services.capture.file_camera, on no
base) and the planner's ``recording`` method: the planner recomposes after every view but plans
none, each goal takes the recording's next view, and the scan ends with the recording. The frames
carry no masks, so the segmentation expert segments them. With a SceneSpec of the recorded room
the recomposition is scored as a demo's is (report.json); without one only its outputs are written.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.config import DeploymentConfig, TransportConfig
from common.scene_spec import SceneSpec
from services.app.monitor import ScanProgress
from services.app.scan import ORACLE, merged, run_stack, score, service_specs
from services.capture.file_camera import FileCamera, FileCameraConfig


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
    """The file camera's config: the view grouping of ``config.camera`` on this recording."""
    return FileCameraConfig(**{**config.camera.__dict__, "recording": str(Path(config.recording).resolve()),
                               "odometry": str(Path(config.odometry).resolve()) if config.odometry else ""})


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
                    "file": camera.__dict__},
        "fusion": {"checkpoint_dir": str(out / "state"),
                   "segmentation": {"enabled": True, "preset": config.segmentation}},
        "retrieval": {"catalog_dir": str(catalog_root)},
        "planner": {"method": "recording", "max_views": config.max_views, "catalog": str(catalog_root)},
        "recorder": {"out_dir": str(out), "catalog": str(catalog_root)},
    }
    scan = f"file-{Path(config.recording).stem}-{int(time.time() * 1000)}"
    return DeploymentConfig(robot="robot0", scan=scan, services=merged(services, config.services),
                            transport=TransportConfig())


def run_scan_file(config: ScanFileConfig, on_progress: Callable[[ScanProgress], None] | None = None) -> dict[str, Any]:
    """Scan the recording; returns the report (also ``out/report.json``, scored when a scene is given)."""
    from sim.catalog import open_catalog

    out = Path(config.out)
    camera = camera_config(config)
    check_recording(camera)
    spec = SceneSpec.load(config.scene) if config.scene else None
    out.mkdir(parents=True, exist_ok=True)
    catalog = open_catalog(config.catalog)
    deployment = deployment_for(config, camera, catalog.root, out)
    started = time.monotonic()
    progress = run_stack(deployment, service_specs(config.segmentation, config.workers), out, listen=config.listen,
                         timeout_s=config.timeout_s, on_progress=on_progress)
    wall_s = time.monotonic() - started
    report: dict[str, Any] = {"method": "recording", "recording": str(config.recording), "scan": deployment.scan,
                              "segmentation": config.segmentation}
    if spec is not None:
        report.update(scene=spec.name, **score(spec, catalog, out, progress, wall_s))
    else:
        report.update(views=len(progress.views), wall_s=wall_s,
                      done_reason=progress.done.reason if progress.done else "")
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return report
