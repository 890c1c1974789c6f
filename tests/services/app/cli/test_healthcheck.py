"""``recompose healthcheck``: a service loop's heartbeat file, fresh while it turns, stale when stuck."""

from __future__ import annotations

import os
import threading
import time

import stack_services  # tests/support, on sys.path via conftest
from typer.testing import CliRunner

from common.config import DeploymentConfig, TransportConfig
from services.app.cli import app
from services.app.launcher import EmbeddedRouter


def _check(heartbeat, *args):
    return CliRunner().invoke(app, ["healthcheck", *args], env={"RECOMPOSE__HEARTBEAT_FILE": str(heartbeat)})


def test_a_running_loop_keeps_its_heartbeat_fresh_and_a_stale_one_is_unhealthy(tmp_path):
    heartbeat = tmp_path / "heartbeat"
    assert _check(heartbeat).exit_code == 1  # no beat yet
    router = EmbeddedRouter()
    service = stack_services.GoalEcho(DeploymentConfig(robot="r1", scan="s1", heartbeat_file=str(heartbeat),
                                                       transport=TransportConfig(connect=[router.endpoint])))
    loop = threading.Thread(target=service.run_forever, daemon=True)
    loop.start()
    try:
        deadline = time.monotonic() + 20
        while not heartbeat.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        first = heartbeat.stat().st_mtime
        time.sleep(1.6)
        assert heartbeat.stat().st_mtime > first  # touched again while the loop turns
        result = _check(heartbeat)
        assert result.exit_code == 0 and "healthy" in result.output
    finally:
        service.stop()
        loop.join(10)
        router.close()
    past = time.time() - 1000
    os.utime(heartbeat, (past, past))  # a loop that stopped beating 1000 s ago
    result = _check(heartbeat, "--max-age-s", "180")
    assert result.exit_code == 1 and "last beat 1000 s ago" in result.output


def test_without_a_heartbeat_file_configured_it_says_so():
    result = CliRunner().invoke(app, ["healthcheck"], env={})
    assert result.exit_code == 2 and "heartbeat_file" in result.output
