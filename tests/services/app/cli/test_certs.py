"""``recompose certs``: from an empty directory to a router and a service talking over its files."""

from __future__ import annotations

import json
import shutil
import time

import pytest
from acl_site import free_port
from typer.testing import CliRunner

from common.config import TransportConfig
from common.transport import open_session
from services.app.cli import app

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")


def _recompose(*argv: str) -> str:
    result = CliRunner().invoke(app, list(argv))
    assert result.exit_code == 0, result.output
    return result.output


def test_init_issue_acl_revoke_then_the_written_configs_run(tmp_path):
    ca = str(tmp_path / "ca")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    _recompose("certs", "init", "--dir", ca)
    _recompose("certs", "issue", "router", "--host", "robot", "--ip", "127.0.0.1", "--dir", ca,
               "--tls-dir", str(tmp_path / "ca" / "robot"))
    _recompose("certs", "acl", "--dir", ca, "--host", "robot", "--listen", endpoint, "--robot", "r0",
               "--tls-dir", str(tmp_path / "ca" / "robot"))
    for role, host in (("capture", "robot"), ("planner", "ws")):
        _recompose("certs", "issue", role, "--host", host, "--connect", endpoint, "--dir", ca,
                   "--tls-dir", str(tmp_path / "ca" / host))
    router_config = tmp_path / "ca" / "robot" / "router.json5"
    control = json.loads(router_config.read_text().split("\n", 1)[1])["access_control"]
    assert {s["id"] for s in control["subjects"]} == {"capture", "planner"}, "issue must regenerate the ACL"

    router = open_session(TransportConfig(mode="router", connect=[], zenoh_config=str(router_config)))
    capture = open_session(TransportConfig(connect=[], zenoh_config=str(tmp_path / "ca" / "robot" / "capture.json5")))
    planner = open_session(TransportConfig(connect=[], zenoh_config=str(tmp_path / "ca" / "ws" / "planner.json5")))
    try:
        def goals_on(key_expr: str, wait_s: float) -> list:
            goals = []
            subscriber = capture.declare_subscriber(key_expr, goals.append)
            deadline = time.monotonic() + wait_s
            while not goals and time.monotonic() < deadline:
                planner.put("recompose/r0/nav/goal", b"goal")
                time.sleep(0.05)
            subscriber.undeclare()
            return goals

        assert not goals_on("recompose/*/nav/goal", 0.6), "certs acl --robot r0 grants robot r0's topics only"
        assert goals_on("recompose/r0/nav/goal", 3.0), "the planner's goal did not reach capture"
    finally:
        for session in (planner, capture, router):
            session.close()

    output = _recompose("certs", "revoke", "planner@ws", "--dir", ca)
    assert "revoked planner@ws#" in output and "restart its router" in output
    control = json.loads(router_config.read_text().split("\n", 1)[1])["access_control"]
    revoked = next(s for s in control["subjects"] if s["id"] == "revoked")
    assert revoked["cert_common_names"][0].startswith("planner@ws#")
    assert "planner" not in {s["id"] for s in control["subjects"]}


def test_issue_refuses_an_unknown_role_and_a_service_without_a_router_endpoint(tmp_path):
    ca = str(tmp_path / "ca")
    _recompose("certs", "init", "--dir", ca)
    unknown = CliRunner().invoke(app, ["certs", "issue", "intruder", "--host", "ws", "--dir", ca,
                                       "--connect", "tls/127.0.0.1:7447"])
    assert unknown.exit_code != 0 and "expected one of" in unknown.output
    no_connect = CliRunner().invoke(app, ["certs", "issue", "planner", "--host", "ws", "--dir", ca])
    assert no_connect.exit_code != 0 and "--connect" in no_connect.output
