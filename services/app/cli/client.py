"""What the client commands (``scan``, ``view``, ``replay``) share: a deployment's transport as a
Zenoh client of its router, and a session on it that fails with one line instead of a traceback."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    import zenoh

    from common.config import DeploymentConfig, TransportConfig


def client_deployment(config: Path | None, connect: list[str] | None) -> tuple[DeploymentConfig, TransportConfig]:
    """The deployment of ``config`` (a bad file: typer.BadParameter) and its transport as a client,
    connecting to ``connect`` when given, else to the deployment's endpoints."""
    from common.config import load_deployment

    try:
        deployment = load_deployment(config)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    transport = replace(deployment.transport, mode="client", listen=[], **({"connect": connect} if connect else {}))
    return deployment, transport


def open_client(transport: TransportConfig, timeout_s: float, role: str | None = None) -> zenoh.Session:
    """A session on ``transport`` for a client of ``role`` (its receive limit, see
    common.transport.receive_limit), waiting up to ``timeout_s`` for the router; exits 1 saying
    why when none answers."""
    from common.transport import open_session

    try:
        return open_session(transport, retry_s=timeout_s, role=role)
    except ConnectionError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
