"""``recompose scan start|pause|resume|stop``: the operator's control of a running scan (docs/operator.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

scan_app = typer.Typer(no_args_is_help=True, help="Control a running scan: let the robot move, hold it, end the scan.")

ConfigOption = Annotated[Path | None, typer.Option("--config", "-c", help="Deployment config (its robot and "
                                                                          "transport: router, TLS identity).")]
RobotOption = Annotated[str | None, typer.Option(help="Robot id (default: the deployment's).")]
ConnectOption = Annotated[list[str] | None, typer.Option(help="Router endpoint (repeatable; default: the "
                                                              "deployment's).")]
ReasonOption = Annotated[str, typer.Option(help="Who or why, for the robot's logs.")]
TimeoutOption = Annotated[float, typer.Option(help="How long to wait for capture's answer, seconds.")]


def _send(command: str, config: Path | None, robot: str | None, connect: list[str] | None, reason: str,
          timeout: float) -> None:
    """Send one command and print capture's answer; exit 1 when none came."""
    from services.app.cli.client import client_deployment, open_client
    from services.app.operator import NoAnswer, send_command

    deployment, transport = client_deployment(config, connect)
    robot = robot or deployment.robot
    session = open_client(transport, timeout, role="operator")
    try:
        state = send_command(session, robot, command, reason, timeout)
    except NoAnswer as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    finally:
        session.close()
    held = f" (held: {', '.join(state.holds)})" if state.holds else ""
    typer.echo(f"robot {robot}: {state.state}{held}")


def start(config: ConfigOption = None, robot: RobotOption = None, connect: ConnectOption = None,
          reason: ReasonOption = "", timeout: TimeoutOption = 5.0) -> None:
    """Let the base move: a real base (ros2, nav2) holds still until the scan is started."""
    _send("start", config, robot, connect, reason, timeout)


def pause(config: ConfigOption = None, robot: RobotOption = None, connect: ConnectOption = None,
          reason: ReasonOption = "", timeout: TimeoutOption = 5.0) -> None:
    """Stop the base now and hold it; the goal under way goes on after resume."""
    _send("pause", config, robot, connect, reason, timeout)


def resume(config: ConfigOption = None, robot: RobotOption = None, connect: ConnectOption = None,
           reason: ReasonOption = "", timeout: TimeoutOption = 5.0) -> None:
    """Move again after a pause, or after an e-stop that has been released."""
    _send("resume", config, robot, connect, reason, timeout)


def stop(config: ConfigOption = None, robot: RobotOption = None, connect: ConnectOption = None,
         reason: ReasonOption = "", timeout: TimeoutOption = 5.0) -> None:
    """Stop the base for good and end the scan (its outputs are written as for any scan's end)."""
    _send("stop", config, robot, connect, reason, timeout)


def register(app: typer.Typer) -> None:
    for command in (start, pause, resume, stop):
        scan_app.command(command.__name__)(command)
    app.add_typer(scan_app, name="scan")
