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
    """Run one service until SIGTERM or Ctrl-C."""
    from common.config import load_deployment
    from common.extras import missing_extra, require
    from common.logs import setup_logging
    from services.app.registry import SERVICE_EXTRAS, service_class

    if service in SERVICE_EXTRAS:
        require(SERVICE_EXTRAS[service], f"recompose run {service}")
    try:
        deployment = load_deployment(config)
        cls = service_class(service)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    setup_logging(f"{cls.name}/{instance or '-'}")
    try:
        cls(deployment, instance).run_forever()
    except ModuleNotFoundError as exc:  # e.g. capture's simulated body without the sim extra
        explained = missing_extra(exc, f"recompose run {service}")
        if explained is None:
            raise
        raise explained from exc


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
