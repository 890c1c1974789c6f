"""``recompose certs init | issue | revoke | acl | list``: certificates and the router's ACL.

A CA directory holds ``ca.pem``, ``ca-key.pem`` (keep it off the robot and the workstation) and
``index.json``; ``<dir>/<host>/`` holds what to copy to that machine's ``--tls-dir``
(``/etc/recompose/tls`` by default): ``ca.pem``, each role's certificate and key, each role's
zenoh client config ``<role>.json5`` and, on the robot, ``router.json5``. See docs/deployment.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common import acl, certs

certs_app = typer.Typer(no_args_is_help=True, help="Certificates and the router's access-control list.")

DirOption = Annotated[Path, typer.Option("--dir", help="The CA directory.")]
TlsDirOption = Annotated[Path, typer.Option("--tls-dir", help="Where the host's files will be on that machine.")]
DEFAULT_TLS_DIR = Path("/etc/recompose/tls")


def _refresh(directory: Path) -> None:
    """Regenerate the router config after an issue or a revocation, and say what to do next."""
    try:
        written = acl.refresh_router_config(directory)
    except ValueError as exc:  # e.g. the router's own certificate was just revoked
        typer.echo(f"router config not regenerated: {exc}", err=True)
        return
    if written is not None:
        typer.echo(f"wrote {written}: copy it to the robot and restart its router to apply it", err=True)
    else:
        typer.echo("no router config yet: run `recompose certs acl` once the router certificate exists", err=True)


@certs_app.command("init")
def init(directory: DirOption,
         days: Annotated[int, typer.Option(help="CA lifetime, days.")] = certs.CA_DAYS) -> None:
    """Create the CA (``ca.pem``, ``ca-key.pem`` mode 0600, ``index.json``)."""
    try:
        path = certs.init_ca(directory, days=days)
    except (FileExistsError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(f"CA {path} (key {directory / 'ca-key.pem'}: keep it offline)")


@certs_app.command("issue")
def issue(role: Annotated[str, typer.Argument(help=f"One of {', '.join(acl.ROLES)}.")],
          host: Annotated[str, typer.Option(help="The machine it is for (its files go to <dir>/<host>/).")],
          directory: DirOption,
          ip: Annotated[list[str] | None, typer.Option(help="IP subject alternative name (repeatable).")] = None,
          dns: Annotated[list[str] | None, typer.Option(help="Extra DNS name (repeatable; the host is one).")] = None,
          days: Annotated[int, typer.Option(help="Lifetime, days.")] = certs.CERT_DAYS,
          connect: Annotated[list[str] | None, typer.Option(help="The router's endpoint for this role's client "
                                                                 "config, e.g. tls/10.0.0.2:7447 (repeatable).")] = None,
          tls_dir: TlsDirOption = DEFAULT_TLS_DIR) -> None:
    """Issue one role's certificate for one machine (and its zenoh client config)."""
    try:
        acl.check_role(role)
        if role != acl.ROUTER_ROLE and not connect:
            raise ValueError("--connect: a service role needs the router's endpoint, e.g. tls/10.0.0.2:7447 "
                             "(tls/127.0.0.1:7447 on the robot itself)")
        entry = certs.issue(directory, role, host, ips=ip or [], dns=dns or [], days=days)
    except (FileNotFoundError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(f"issued {entry.common_name} ({', '.join(entry.sans)}), valid until {entry.not_after}")
    if role != acl.ROUTER_ROLE:
        written = acl.write_config(directory / host / f"{role}.json5", acl.client_config(role, connect, tls_dir),
                                   f"{role} on {host}: mutual-TLS client of the robot's router")
        typer.echo(f"wrote {written}: RECOMPOSE_ZENOH_CONFIG={tls_dir / written.name} recompose run {role} ...")
    _refresh(directory)


@certs_app.command("revoke")
def revoke(name: Annotated[str, typer.Argument(help="A common name (planner@ws1#7), or role@host for all of them.")],
           directory: DirOption) -> None:
    """Revoke certificates: the regenerated router ACL denies their common names."""
    try:
        revoked = certs.revoke(directory, name)
    except (FileNotFoundError, KeyError) as exc:
        raise typer.BadParameter(str(exc.args[0] if exc.args else exc)) from exc
    for entry in revoked:
        typer.echo(f"revoked {entry.common_name}")
    _refresh(directory)


@certs_app.command("acl")
def write_acl(directory: DirOption,
              host: Annotated[str, typer.Option(help="The robot, whose router certificate serves TLS.")],
              listen: Annotated[list[str], typer.Option(help="tls/<address>:<port> to listen on (repeatable); "
                                                             "the robot's address toward the workstation and "
                                                             "tls/127.0.0.1:7447 for its own services.")],
              tls_dir: TlsDirOption = DEFAULT_TLS_DIR,
              robot: Annotated[str | None, typer.Option(help="Grant per-robot topics of this robot id only "
                                                             "(the deployment's `robot`); default any.")] = None,
              ) -> None:
    """Write ``<dir>/<host>/router.json5``: TLS on ``--listen`` only, with the least-privilege ACL."""
    try:
        written = acl.write_router_config(directory, host, listen, tls_dir, robot)
    except (FileNotFoundError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(f"wrote {written}: RECOMPOSE_ZENOH_CONFIG={tls_dir / 'router.json5'} recompose router")


@certs_app.command("list")
def list_certificates(directory: DirOption) -> None:
    """Every certificate issued: common name, expiry, revoked or not."""
    try:
        entries = certs.issued(directory)
    except FileNotFoundError as exc:
        raise typer.BadParameter(str(exc)) from exc
    for entry in entries:
        typer.echo(f"{entry.common_name}\t{entry.not_after}\t{'revoked' if entry.revoked else 'live'}")


def register(app: typer.Typer) -> None:
    app.add_typer(certs_app, name="certs")
