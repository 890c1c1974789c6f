"""``recompose demo``: the whole distributed scan of one simulated room on this machine."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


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
         timeout_s: Annotated[float, typer.Option(help="Give up after this many seconds.")] = 1800.0) -> None:
    """Scan a room with every service as its own process; write the recomposition and report.json."""
    from rich.console import Console

    from services.app.cli.live_scan import run_live
    from services.app.scan import DemoConfig, run_demo

    console = Console(stderr=True)
    config = DemoConfig(out=out, seed=seed, scene=scene, method=method, max_views=max_views, listen=listen,
                        renderer=renderer, catalog=catalog, timeout_s=timeout_s, segmentation=segmentation,
                        odometry_model=odometry_model, localisation=localisation, robot_bridge=robot_bridge)
    report = run_live("demo", lambda on_progress: run_demo(config, on_progress=on_progress))
    keys = ("DC", "TC", "NBV", "SC", "CA", "PA", "PE", "GE", "ATE_m", "ATE_odometry_m", "n_gt", "n_pred", "wall_s")
    console.print("  ".join(f"{k} {report[k]:.3g}" if isinstance(report[k], float) else f"{k} {report[k]}"
                            for k in keys if report.get(k) is not None))
    console.print(f"outputs in {out}/: recomposition.json scene.glb topdown.png recording.mcap report.json")
    typer.echo(json.dumps({k: report[k] for k in keys if k in report}))


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
