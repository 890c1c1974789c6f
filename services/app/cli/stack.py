"""``recompose run SERVICE`` and ``recompose router``: what containers and the launcher run."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

ConfigOption = Annotated[Path | None, typer.Option("--config", "-c", help="Deployment config (YAML or JSON5).")]


def run(service: Annotated[str, typer.Argument(help="capture, fusion, perception, retrieval, planner, "
                                                    "recorder, or module:Class")],
        config: ConfigOption = None,
        instance: Annotated[str | None, typer.Option(help="Instance / worker id (default: per service).")] = None,
        ) -> None:
    """Run one service until SIGTERM or Ctrl-C (exit 0) or a fatal error (exit 1)."""
    from common.config import load_deployment
    from common.extras import require
    from common.logs import setup_logging
    from common.service_process import exit_process, run_service
    from services.app.registry import SERVICE_EXTRAS, service_class

    if service in SERVICE_EXTRAS:
        require(SERVICE_EXTRAS[service], f"recompose run {service}")
    try:
        deployment = load_deployment(config)
        cls = service_class(service)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    setup_logging(f"{cls.name}/{instance or '-'}")
    exit_process(run_service(cls(deployment, instance)))


def router(config: ConfigOption = None,
           listen: Annotated[list[str] | None, typer.Option(help="Endpoint to listen on (repeatable).")] = None,
           ) -> None:
    """Run a Zenoh router (no zenohd binary needed) until SIGTERM or Ctrl-C."""
    from dataclasses import replace

    from common.config import DEFAULT_ROUTER, load_deployment
    from common.logs import setup_logging
    from common.transport import open_session

    setup_logging("router")
    transport = load_deployment(config).transport
    endpoints = listen or transport.listen or ([] if transport.zenoh_config else [DEFAULT_ROUTER])
    session = open_session(replace(transport, mode="router", listen=endpoints, connect=[]))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    where = ", ".join(endpoints) if endpoints else f"the endpoints of {transport.zenoh_config}"
    typer.echo(f"router {session.zid()} listening on {where}", err=True)
    stop.wait()
    session.close()


def register(app: typer.Typer) -> None:
    app.command("run")(run)
    app.command("router")(router)
