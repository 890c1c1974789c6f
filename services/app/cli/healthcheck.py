"""``recompose healthcheck``: is this container's service loop still turning? (a container healthcheck)

A service whose deployment names a ``heartbeat_file`` touches it from its loop about once a
second; a loop stuck in a handler, or a process that hangs, stops touching it. The check reads
only the file's age, so it costs nothing and needs no network access or certificate.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer


def healthcheck(config: Annotated[Path | None, typer.Option("--config", "-c", help="Deployment config.")] = None,
                max_age_s: Annotated[float, typer.Option(help="Oldest heartbeat still healthy, seconds "
                                                              "(an expert call may hold the loop a minute).")] = 180.0,
                ) -> None:
    """Exit 0 when the service's heartbeat file is fresh, 1 when it is stale or missing."""
    from common.config import load_deployment

    try:
        heartbeat = load_deployment(config).heartbeat_file
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    if not heartbeat:
        raise typer.BadParameter("no heartbeat_file in the deployment (RECOMPOSE__HEARTBEAT_FILE)")
    try:
        age = time.time() - Path(heartbeat).stat().st_mtime
    except OSError:
        typer.echo(f"unhealthy: no heartbeat at {heartbeat} yet", err=True)
        raise typer.Exit(1) from None
    if age > max_age_s:
        typer.echo(f"unhealthy: the loop last beat {age:.0f} s ago (limit {max_age_s:.0f} s)", err=True)
        raise typer.Exit(1)
    typer.echo(f"healthy: beat {age:.1f} s ago")


def register(app: typer.Typer) -> None:
    app.command("healthcheck")(healthcheck)
