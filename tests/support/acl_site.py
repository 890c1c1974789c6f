"""A test site for the ACL tests: a CA, one certificate per identity, a real router on loopback.

Identities are named after what they hold: each role's certificate, a revoked planner and a
revoked perception certificate, an ``intruder`` (a certificate of the same CA whose common name
is in no role) and ``stranger`` (a certificate of another CA).
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from common import acl, certs

ROBOT_HOST, WORKSTATION_HOST = "robot", "ws"
HOSTS = {"capture": ROBOT_HOST, "fusion": ROBOT_HOST, "bridge": ROBOT_HOST, "planner": WORKSTATION_HOST,
         "recorder": WORKSTATION_HOST, "perception": WORKSTATION_HOST, "retrieval": WORKSTATION_HOST,
         "operator": "laptop", "viewer": "laptop"}
"""Where each role's certificate is issued, as in the robot + workstation split."""


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass
class Site:
    """The CA directory, the router and where clients find their files."""

    directory: Path
    router_endpoint: str
    router: zenoh.Session
    identity_files: dict[str, tuple[Path, Path]] = field(default_factory=dict)
    """Identity -> (certificate, key)."""

    def client_config(self, identity: str | None, endpoint: str | None = None) -> dict:
        """A client config for ``identity`` (None: no client certificate at all)."""
        config = acl.client_config("planner", [endpoint or self.router_endpoint], self.directory / WORKSTATION_HOST)
        tls = config["transport"]["link"]["tls"]
        if identity is None:
            del tls["connect_certificate"], tls["connect_private_key"]
        else:
            tls["connect_certificate"], tls["connect_private_key"] = map(str, self.identity_files[identity])
        return config

    def open(self, identity: str | None, endpoint: str | None = None) -> zenoh.Session:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(self.client_config(identity, endpoint))))

    def close(self) -> None:
        self.router.close()


def _keep(directory: Path, name: str, entry_host: str, role: str) -> tuple[Path, Path]:
    """Move a just-issued certificate aside, so a later issue of the same role and host keeps it."""
    machine = directory / entry_host
    kept = machine / f"{name}.pem", machine / f"{name}-key.pem"
    (machine / f"{role}.pem").replace(kept[0])
    (machine / f"{role}-key.pem").replace(kept[1])
    return kept


def make_site(directory: Path, extra_listen: list[str] = ()) -> Site:
    """Issue every identity, generate the router config and open the router."""
    certs.init_ca(directory)
    certs.issue(directory, acl.ROUTER_ROLE, ROBOT_HOST, ips=["127.0.0.1"] + [e.split("/")[1].rsplit(":", 1)[0]
                                                                         for e in extra_listen])
    files = {}
    for name, role in (("revoked-planner", "planner"), ("revoked-perception", "perception")):
        entry = certs.issue(directory, role, "ws2")
        certs.revoke(directory, entry.common_name)
        files[name] = _keep(directory, name, "ws2", role)
    certs.issue(directory, "intruder", "ws3")
    files["intruder"] = _keep(directory, "intruder", "ws3", "intruder")
    for role, host in HOSTS.items():
        certs.issue(directory, role, host)
        files[role] = (directory / host / f"{role}.pem", directory / host / f"{role}-key.pem")
    other = directory / "other-ca"
    certs.init_ca(other)
    certs.issue(other, "planner", WORKSTATION_HOST)
    files["stranger"] = (other / WORKSTATION_HOST / "planner.pem", other / WORKSTATION_HOST / "planner-key.pem")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    path = acl.write_router_config(directory, ROBOT_HOST, [endpoint, *extra_listen], directory / ROBOT_HOST)
    router = zenoh.open(zenoh.Config.from_file(str(path)))
    return Site(directory, endpoint, router, files)


def eventually(check: Callable[[], bool], timeout_s: float) -> bool:
    """True as soon as ``check()`` is, False if it never was within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if check():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
