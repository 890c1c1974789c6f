"""``recompose view``: a live rerun view of a running scan, attached to any stack (docs/viewer.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.extras import needs


@needs("workstation", "recompose view")
def view(config: Annotated[Path | None, typer.Option("--config", "-c", help="Deployment config (its robot and "
                                                                            "transport: router, TLS identity).")] = None,
         connect: Annotated[list[str] | None, typer.Option(help="Router endpoint (repeatable; default: the "
                                                                "deployment's).")] = None,
         robot: Annotated[str | None, typer.Option(help="Robot id (default: the deployment's).")] = None,
         scan: Annotated[str | None, typer.Option(help="The scan to show (default: the first one seen).")] = None,
         save: Annotated[Path | None, typer.Option(help="Write the recording to this .rrd file (needs no "
                                                        "display).")] = None,
         web: Annotated[bool, typer.Option(help="Serve rerun's web viewer on loopback and print its URL.")] = False,
         spawn: Annotated[bool, typer.Option(help="Spawn the native viewer (the default when neither --save nor "
                                                  "--web is given).")] = False,
         max_frame_hz: Annotated[float, typer.Option(min=0.01, help="Most RGB-D frames logged per second.")] = 2.0,
         catalog: Annotated[Path | None, typer.Option(help="Catalog root for the models' meshes (default: the "
                                                           "cache dir).")] = None,
         exit_on_done: Annotated[bool, typer.Option(help="Exit once the scan is done (else run until Ctrl-C).")] = False,
         timeout: Annotated[float, typer.Option(help="How long to wait for the router, seconds.")] = 10.0) -> None:
    """Show a running scan live: the camera, fused clouds, occupancy, layout, the CAD models, the
    planner's heat and candidate views, the next goal and the path driven."""
    import logging

    from services.app.cli.client import client_deployment, open_client
    from services.app.launcher import Interrupted, raise_on_termination
    from services.app.viewer.entities import LogConfig
    from services.app.viewer.live import ScanViewer, ViewerConfig
    from services.app.viewer.sinks import Outputs, close_recording, open_recording

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    deployment, transport = client_deployment(config, connect)
    robot = robot or deployment.robot
    outputs = Outputs(save=save, web=web, spawn=spawn or (save is None and not web))
    try:
        recording, where = open_recording(outputs, f"{robot} {scan or 'live'}")
    except ValueError as exc:
        typer.echo(f"error: {exc} (--web, --save PATH)", err=True)
        raise typer.Exit(1) from None
    try:
        session = open_client(transport, timeout)
    except typer.Exit:
        close_recording(recording)
        raise
    viewer = ScanViewer(session, robot, recording, ViewerConfig(
        max_frame_hz=max_frame_hz, scan=scan, log=LogConfig(catalog=str(catalog) if catalog else None)))
    for line in where:
        typer.echo(line, err=True)
    typer.echo(f"watching robot {robot} on {', '.join(transport.connect)}" + ("" if exit_on_done else "; Ctrl-C ends"),
               err=True)
    raise_on_termination()
    try:
        viewer.run(until_done=exit_on_done)
    except Interrupted:
        pass
    finally:
        viewer.close()
        close_recording(recording)
        typer.echo(viewer.stats.line(), err=True)


def register(app: typer.Typer) -> None:
    app.command("view")(view)
