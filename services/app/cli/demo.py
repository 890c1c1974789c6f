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
         timeout_s: Annotated[float, typer.Option(help="Give up after this many seconds.")] = 1800.0) -> None:
    """Scan a room with every service as its own process; write the recomposition and report.json."""
    from rich.console import Console
    from rich.live import Live

    from services.app.launcher import Interrupted, StackError, raise_on_termination
    from services.app.scan import DemoConfig, run_demo

    console = Console(stderr=True)
    config = DemoConfig(out=out, seed=seed, scene=scene, method=method, max_views=max_views, listen=listen,
                        renderer=renderer, catalog=catalog, timeout_s=timeout_s, segmentation=segmentation,
                        odometry_model=odometry_model, localisation=localisation)
    raise_on_termination()  # SIGTERM stops the whole stack, then exits 128 + signal
    try:
        with Live(console=console, refresh_per_second=4, transient=False) as live:
            report = run_demo(config, on_progress=lambda p: live.update(p.line()))
    except Interrupted as exc:
        console.print(f"[red]demo stopped:[/red] {exc}; every service was stopped")
        raise typer.Exit(128 + exc.signum) from exc
    except (StackError, ValueError) as exc:
        console.print(f"[red]demo failed:[/red] {exc}")
        raise typer.Exit(1) from exc
    keys = ("DC", "TC", "NBV", "SC", "CA", "PA", "PE", "GE", "ATE_m", "ATE_odometry_m", "n_gt", "n_pred", "wall_s")
    console.print("  ".join(f"{k} {report[k]:.3g}" if isinstance(report[k], float) else f"{k} {report[k]}"
                            for k in keys if report.get(k) is not None))
    console.print(f"outputs in {out}/: recomposition.json scene.glb topdown.png recording.mcap report.json")
    typer.echo(json.dumps({k: report[k] for k in keys if k in report}))


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
