"""``recompose scan-file`` and ``recompose sim record``: recorded sessions in, CAD scenes out (docs/recordings.md);
``recompose sim ros2``: the simulator as a ROS 2 robot (docs/ros2.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

sim_app = typer.Typer(no_args_is_help=True, help="The simulator as a sensor: recordings of simulated scans, or a "
                      "ROS 2 robot.")

FIGURES = ("CA", "PA", "PE", "GE", "ATE_m", "n_gt", "n_pred", "views", "wall_s")
"""The report's figures printed on the last line."""


def _summary(report: dict) -> str:
    return "  ".join(f"{k} {report[k]:.3g}" if isinstance(report[k], float) else f"{k} {report[k]}"
                     for k in FIGURES if report.get(k) is not None)


def scan_file(recording: Annotated[Path, typer.Argument(help="RealSense .bag/.db3, ScanNet .sens, or a session's "
                                                             "recording.mcap.", exists=True, dir_okay=False)],
              out: Annotated[Path, typer.Option(help="Output directory.")] = Path("out/scan-file"),
              odometry: Annotated[Path | None, typer.Option(help="TUM trajectory of the camera (t tx ty tz qx qy qz "
                                                                 "qw); without one a RealSense recording is tracked "
                                                                 "from its frames.",
                                                            exists=True, dir_okay=False)] = None,
              scene: Annotated[Path | None, typer.Option(help="SceneSpec of the recorded room: score against it "
                                                              "into report.json.", exists=True, dir_okay=False)] = None,
              truth: Annotated[Path | None, typer.Option(help="True camera trajectory (TUM; sim record's .truth.tum), "
                                                              "for scoring only: ATE, and where a tracked "
                                                              "recording lies in the SceneSpec's world.",
                                                         exists=True, dir_okay=False)] = None,
              catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None,
              segmentation: Annotated[str, typer.Option(help="Segmentation preset: learned or classical.")] = "learned",
              camera_motion: Annotated[str, typer.Option(help="Tracking a recording without odometry: how the camera "
                                                              "moved, rigid (hand-held) or level (on a base: fixed "
                                                              "height, no roll).")] = "rigid",
              view_translation_m: Annotated[float, typer.Option(min=0.0, help="A new view once the camera moved "
                                                                              "this far...")] = 0.3,
              view_rotation_deg: Annotated[float, typer.Option(min=0.0, help="... or turned this much.")] = 20.0,
              max_views: Annotated[int, typer.Option(min=1, help="Stop after this many views.")] = 1000,
              timeout_s: Annotated[float, typer.Option(help="Give up after this many seconds.")] = 3600.0) -> None:
    """Recompose a recorded room offline: recomposition.json, scene.glb, topdown.png (and report.json)."""
    from rich.console import Console

    from services.app.cli.live_scan import run_live
    from services.app.scan_file import ScanFileConfig, run_scan_file
    from services.capture.file_camera import FileCameraConfig
    from services.capture.recordings import RecordingError
    from services.capture.recordings.tracking import MOTIONS, TrackingConfig

    if camera_motion not in MOTIONS:
        raise typer.BadParameter(f"--camera-motion: expected one of {', '.join(MOTIONS)}, got {camera_motion!r}")
    console = Console(stderr=True)
    config = ScanFileConfig(recording=recording, out=out, odometry=odometry, scene=scene, truth=truth, catalog=catalog,
                            segmentation=segmentation, max_views=max_views, timeout_s=timeout_s,
                            camera=FileCameraConfig(view_translation_m=view_translation_m,
                                                    view_rotation_deg=view_rotation_deg,
                                                    tracking=TrackingConfig(motion=camera_motion)))
    report = run_live("scan-file", lambda on_progress: run_scan_file(config, on_progress=on_progress),
                      errors=(RecordingError,))
    console.print(_summary(report))
    console.print(f"outputs in {out}/: recomposition.json scene.glb topdown.png recording.mcap report.json")
    typer.echo(json.dumps({k: report[k] for k in FIGURES if k in report}))


@sim_app.command("record")
def record(out: Annotated[Path, typer.Option(help="The RealSense recording to write (*.db3).")],
           seed: Annotated[int | None, typer.Option(help="Room seed (a generated test-split room).")] = None,
           scene: Annotated[Path | None, typer.Option(help="Scan this SceneSpec instead.", exists=True,
                                                      dir_okay=False)] = None,
           odometry_out: Annotated[Path | None, typer.Option(help="The TUM odometry sidecar (default: OUT with "
                                                                  "suffix .tum).")] = None,
           max_views: Annotated[int, typer.Option(min=1, help="View budget of the scan.")] = 40,
           sweep: Annotated[bool, typer.Option(help="Write a hand-held video along the scan's camera path (a frame "
                                                    "every --sweep-step-m / --sweep-step-deg) instead of the "
                                                    "scan's own frames: what scan-file tracks without odometry.")] = False,
           sweep_step_m: Annotated[float, typer.Option(min=0.001, help="Sweep: most travel between frames, m.")] = 0.1,
           sweep_step_deg: Annotated[float, typer.Option(min=0.01, help="Sweep: most turn between frames, "
                                                                        "degrees.")] = 5.0,
           renderer: Annotated[str, typer.Option(help="pybullet (lit RGB) or raycast (faster).")] = "pybullet",
           catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None,
           timeout_s: Annotated[float, typer.Option(help="Give up after this many seconds.")] = 1800.0) -> None:
    """Scan a simulated room (an `ours` demo) and write its views as a RealSense recording + odometry."""
    from services.app.cli.live_scan import run_live
    from services.app.scan import DemoConfig
    from services.app.sim_record import Sweep, record_session

    if (seed is None) == (scene is None):
        raise typer.BadParameter("give exactly one of --seed and --scene")
    demo_out = out.with_name(out.stem + "-demo")
    demo = DemoConfig(out=demo_out, seed=seed or 0, scene=scene, max_views=max_views, renderer=renderer,
                      catalog=catalog, timeout_s=timeout_s)
    swept = Sweep(step_m=sweep_step_m, step_deg=sweep_step_deg) if sweep else None
    result = run_live("sim record", lambda on_progress: record_session(demo, out, odometry_out, progress=on_progress,
                                                                       sweep=swept))
    typer.echo(f"{result.frames} frames -> {result.recording} (odometry {result.odometry}, true poses "
               f"{result.truth}); "
               f"the demo scan's outputs and report.json in {demo_out}/")
    typer.echo(json.dumps({k: result.demo[k] for k in FIGURES if k in result.demo}))


@sim_app.command("ros2")
def ros2(seed: Annotated[int, typer.Option(help="Room seed (a generated test-split room); also seeds the depth "
                                                "noise and the odometry's errors.")] = 0,
         scene: Annotated[Path | None, typer.Option(help="Simulate this SceneSpec instead.", exists=True,
                                                    dir_okay=False)] = None,
         listen: Annotated[str | None, typer.Option(help="Be the router, listening here (as zenoh-bridge-ros2dds "
                                                         "does; the default: tcp/127.0.0.1:7447).")] = None,
         connect: Annotated[str | None, typer.Option(help="Connect to this router instead, e.g. "
                                                          "tcp/127.0.0.1:7447.")] = None,
         namespace: Annotated[str, typer.Option(help="The bridge namespace every key is under.")] = "",
         renderer: Annotated[str, typer.Option(help="pybullet (lit RGB) or raycast (faster).")] = "pybullet",
         odometry_model: Annotated[str, typer.Option(help="The base's odometry: drift (a real base's errors) "
                                                          "or perfect.")] = "drift",
         camera_hz: Annotated[float, typer.Option(min=0.1, help="Target camera rate, Hz (slower when the "
                                                                "renderer cannot keep up).")] = 5.0,
         truth_log: Annotated[Path | None, typer.Option(help="Append every frame's true camera pose here (JSON "
                                                             "lines, for scoring; never published).")] = None,
         catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None) -> None:
    """Run the simulator as a ROS 2 robot behind zenoh-bridge-ros2dds: cmd_vel in; odom, tf, tf_static and
    realsense2_camera's colour, aligned depth and camera info out. Stops on SIGTERM or Ctrl-C."""
    import signal
    import threading

    from common.config import DEFAULT_ROUTER, TransportConfig
    from services.app.sim_ros2 import SimRos2Robot, SimRos2RobotConfig
    from services.capture.backends import SimBackendConfig
    from sim.odometry import OdometryModelConfig

    if listen is not None and connect is not None:
        raise typer.BadParameter("give at most one of --listen and --connect")
    transport = (TransportConfig(mode="client", connect=[connect]) if connect is not None else
                 TransportConfig(mode="router", connect=[], listen=[listen or DEFAULT_ROUTER]))
    try:
        config = SimRos2RobotConfig(
            sim=SimBackendConfig(scene=str(scene) if scene else None, seed=seed, renderer=renderer,
                                 catalog=str(catalog) if catalog else None,
                                 odometry=OdometryModelConfig(model=odometry_model),
                                 truth_log=str(truth_log) if truth_log else ""),
            namespace=namespace, camera_hz=camera_hz)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    stopping = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stopping.set())
    try:
        robot = SimRos2Robot(config, transport)
    except ValueError as exc:  # a SceneSpec that does not load, a start pose that collides, a bad endpoint
        typer.echo(f"sim ros2 failed: {exc}", err=True)
        raise typer.Exit(1) from exc
    with robot:
        where = f"connected to {connect}" if connect is not None else f"listening on {transport.listen[0]}"
        typer.echo(f"sim ros2: room {robot.simulator.world.spec.name}, {where}, keys under "
                   f"{namespace or '/'!r}: {', '.join(robot.keys.values())}", err=True)
        stopping.wait()
        stats = robot.stats()
    typer.echo(json.dumps(stats))


def register(app: typer.Typer) -> None:
    app.command("scan-file")(scan_file)
    app.add_typer(sim_app, name="sim")
