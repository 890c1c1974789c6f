"""``recompose replay RECORDING.mcap``: a recorded scan re-published onto Zenoh (docs/recordings.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def replay(recording: Annotated[Path, typer.Argument(help="A scan's recording.mcap (also one cut short by a "
                                                          "crash).", exists=True, dir_okay=False)],
           speed: Annotated[float, typer.Option(help="Times the recorded pace (2: twice as fast; inf: as fast as "
                                                     "the network takes them).")] = 1.0,
           connect: Annotated[list[str] | None, typer.Option(help="Router endpoint (repeatable; default: the "
                                                                  "deployment's, tcp/127.0.0.1:7447).")] = None,
           config: Annotated[Path | None, typer.Option("--config", "-c", help="Deployment config (its transport: "
                                                                              "router, TLS identity).")] = None,
           timeout: Annotated[float, typer.Option(help="How long to wait for the router, seconds.")] = 10.0) -> None:
    """Re-publish a recorded scan's messages on their original keys, at the recorded pace, for any
    subscriber or viewer to watch it again."""
    from rich.console import Console
    from rich.progress import Progress

    from common.progress import progress_columns
    from services.app.cli.client import client_deployment, open_client
    from services.recorder.replay import ReplayError, recording_info
    from services.recorder.replay import replay as replay_recording

    if not speed > 0:
        raise typer.BadParameter(f"expected a speed > 0, got {speed}", param_hint="--speed")
    _, transport = client_deployment(config, connect)
    try:
        info = recording_info(recording)
    except ValueError as exc:  # a ReplayError too
        raise typer.BadParameter(str(exc)) from exc
    console = Console(stderr=True)
    scan = f"robot {info.identity['robot']}, scan {info.identity['scan']}" if "scan" in info.identity else "a scan"
    state = "" if info.complete else " (cut short: replaying its complete chunks)"
    console.print(f"replaying {recording} ({scan}){state} onto {', '.join(transport.connect)} at {speed:g}x")
    session = open_client(transport, timeout)
    try:
        with Progress(*progress_columns("replay", "topic"), console=console) as bar:
            task = bar.add_task("replay", total=info.messages, topic="")
            published = replay_recording(session, recording, speed=speed,
                                         on_message=lambda done, message: bar.update(task, completed=done,
                                                                                     topic=message.topic))
    except ReplayError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        typer.echo("replay interrupted", err=True)
        raise typer.Exit(130) from None
    finally:
        session.close()
    typer.echo(f"{published} messages re-published from {recording}")


def register(app: typer.Typer) -> None:
    app.command("replay")(replay)
