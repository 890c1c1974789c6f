"""``recompose demo``: the whole distributed scan of one simulated room on this machine."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

VIEWER_SHOWS = ("web", "spawn", "file")
"""What ``--viewer-show`` may be: rerun's web viewer, the native viewer, or only ``scan.rrd``."""
SCAN_RRD = "scan.rrd"
"""The viewer's recording beside the demo's outputs (with ``--viewer``)."""


def show_scan(out: Path, listen: str, show: str, catalog: Path | None, connect_timeout_s: float):
    """A viewer of the demo's scan (services.app.viewer.live.BackgroundViewer) that connects to
    the router listening on ``listen`` once it is up, recording to ``out/scan.rrd`` and showing it
    as ``show`` says (VIEWER_SHOWS); where to look is printed on stderr."""
    from common.config import DeploymentConfig, TransportConfig
    from services.app.viewer.entities import LogConfig
    from services.app.viewer.live import BackgroundViewer, ViewerConfig
    from services.app.viewer.sinks import Outputs, open_recording

    if show not in VIEWER_SHOWS:
        raise typer.BadParameter(f"expected one of {', '.join(VIEWER_SHOWS)}, got {show!r}", param_hint="--viewer-show")
    try:
        recording, where = open_recording(Outputs(save=out / SCAN_RRD, web=show == "web", spawn=show == "spawn"),
                                          "demo")
    except ValueError as exc:
        raise typer.BadParameter(f"{exc} (--viewer-show web or file)", param_hint="--viewer-show") from None
    for line in where:
        typer.echo(line, err=True)
    robot = DeploymentConfig().robot  # the demo's deployment keeps the default robot id
    return BackgroundViewer(TransportConfig(connect=[listen.replace("0.0.0.0", "127.0.0.1")]), robot, recording,
                            ViewerConfig(log=LogConfig(catalog=str(catalog) if catalog else None)),
                            connect_timeout_s=connect_timeout_s)


def demo(seed: Annotated[int, typer.Option(help="Room seed (a generated test-split room).")] = 0,
         scene: Annotated[Path | None, typer.Option(help="Scan this SceneSpec instead.", exists=True,
                                                    dir_okay=False)] = None,
         out: Annotated[Path, typer.Option(help="Output directory.")] = Path("out/demo"),
         method: Annotated[str, typer.Option(help="ours, classical, frontier, coverage, or an ablation.")] = "ours",
         max_views: Annotated[int, typer.Option(min=1, help="View budget.")] = 40,
         listen: Annotated[str | None, typer.Option(help="Endpoint the embedded router listens on, "
                                                         "e.g. tcp/127.0.0.1:7447.")] = None,
         renderer: Annotated[str, typer.Option(help="pybullet (lit RGB) or raycast (faster).")] = "pybullet",
         catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None,
         segmentation: Annotated[str, typer.Option(
             help="Masks from the segmentation expert's preset (learned: the trained network; classical), "
             "or oracle: the simulator's ground truth through its error model.")] = "learned",
         odometry_model: Annotated[str, typer.Option(
             help="The simulated base's odometry: drift (a real base's errors) or perfect.")] = "drift",
         localisation: Annotated[bool, typer.Option(
             help="Register frames against the map to correct odometry's drift.")] = True,
         robot_bridge: Annotated[str, typer.Option(
             help="none: capture runs the simulator; ros2: the simulator runs as a ROS 2 robot (recompose sim "
             "ros2) and capture talks only ROS 2 messages with it.")] = "none",
         timeout_s: Annotated[float, typer.Option(help="Give up after this many seconds.")] = 1800.0,
         robots: Annotated[int, typer.Option(min=1, help="Robots scanning at once on one router and one pool of "
                                                        "each expert: robot i scans room SEED+i into OUT/robot<i>.")] = 1,
         viewer: Annotated[bool, typer.Option(help="Show the scan live in rerun and write DIR/scan.rrd "
                                                   "(docs/viewer.md).")] = False,
         viewer_show: Annotated[str, typer.Option(help="With --viewer: web (serve rerun's web viewer, print its URL), "
                                                        "spawn (the native viewer) or file (scan.rrd only).")] = "web") -> None:
    """Scan a room with every service as its own process; write the recomposition and report.json."""
    from rich.console import Console

    from services.app.cli.live_scan import run_live
    from services.app.launcher import free_port
    from services.app.scan import DemoConfig, run_demo, run_fleet

    console = Console(stderr=True)
    if robots > 1 and (viewer or robot_bridge != "none"):
        raise typer.BadParameter("--robots > 1 runs simulated robots only, without --viewer", param_hint="--robots")
    if viewer:
        listen = listen or f"tcp/127.0.0.1:{free_port()}"
        out.mkdir(parents=True, exist_ok=True)
    shown = show_scan(out, listen, viewer_show, catalog, timeout_s) if viewer else None
    config = DemoConfig(out=out, seed=seed, scene=scene, method=method, max_views=max_views, listen=listen,
                        renderer=renderer, catalog=catalog, timeout_s=timeout_s, segmentation=segmentation,
                        odometry_model=odometry_model, localisation=localisation, robot_bridge=robot_bridge)
    if robots > 1:
        fleet = [replace(config, robot=f"robot{i}", seed=seed + i, out=out / f"robot{i}") for i in range(robots)]
        reports = run_live("demo", lambda on_progress: run_fleet(fleet, on_progress=on_progress))
        for report, one in zip(reports, fleet, strict=True):
            _summarise(console, report, one.out, viewer=False)
        return
    try:
        report = run_live("demo", lambda on_progress: run_demo(config, on_progress=on_progress))
    finally:
        stats = shown.close() if shown is not None else None
    if stats is not None:
        console.print(f"viewer: {stats.line()}")
    _summarise(console, report, out, viewer)


SUMMARY = ("DC", "TC", "NBV", "SC", "CA", "PA", "PE", "GE", "ATE_m", "ATE_odometry_m", "n_gt", "n_pred", "wall_s")
"""The report's figures a demo prints."""


def _summarise(console, report: dict, out: Path, viewer: bool) -> None:
    console.print("  ".join(f"{k} {report[k]:.3g}" if isinstance(report[k], float) else f"{k} {report[k]}"
                            for k in SUMMARY if report.get(k) is not None))
    console.print(f"outputs in {out}/: recomposition.json scene.glb topdown.png recording.mcap report.json"
                  + (f" {SCAN_RRD}" if viewer else ""))
    typer.echo(json.dumps({"robot": report["robot"], **{k: report[k] for k in SUMMARY if k in report}}))


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
