"""The launcher and the service runtime over real processes and Zenoh."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from common import keys
from common.codec import decode
from common.config import DeploymentConfig, TransportConfig
from common.messages import Health, NavGoal, NavStatus, RobotPose
from common.transport import Bus, Publisher, open_session
from services.app.launcher import EmbeddedRouter, RestartPolicy, ServiceSpec, Stack, StackError

SUPPORT = str(Path(__file__).resolve().parents[2] / "support")
ENV = {"PYTHONPATH": SUPPORT}


def _descendants() -> set[int]:
    return {p.pid for p in psutil.Process().children(recursive=True)}


def test_two_service_stack_starts_works_and_leaves_nothing_behind():
    before = _descendants()
    deployment = DeploymentConfig(robot="r1", scan="s1", health_period_s=0.3)
    specs = [ServiceSpec("stack_services:GoalEcho"), ServiceSpec("stack_services:PoolWorker", instance="w0")]
    with Stack(deployment, specs, restart=False, extra_env=ENV) as stack:
        pids = set(stack.pids().values())
        assert len(pids) == 2 and pids <= _descendants()
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        bus = Bus(session, "r1", "s1")
        bus.subscribe(keys.topic("r1", keys.NAV_STATUS), "status")
        bus.subscribe(keys.health("goalecho", "r1-0"), "health")
        time.sleep(0.5)
        goals = Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "s1")
        session.put(keys.topic("r1", keys.NAV_GOAL), b"\x93garbage")  # bad input: counted, not fatal
        Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "old-scan").put(NavGoal(iteration=9))
        goals.put(NavGoal(iteration=4, target=RobotPose(1.0, 2.0, 0.5)))
        status, health = None, None
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and (status is None or health is None
                                              or health.counters.get("received", 0) < 3):
            delivery = bus.inbox.get(timeout=0.5)
            if delivery is None:
                continue
            if delivery.route == "status":
                status = decode(delivery.payload, NavStatus)
            else:
                health = decode(delivery.payload, Health)
        bus.close()
        assert status is not None and status.iteration == 4 and status.state == "reached"
        assert status.pose == RobotPose(1.0, 2.0, 0.5)
        assert health.counters["rejected"] == 1 and health.counters["stale"] == 1
        assert health.counters["received"] == 3 and health.rss_mb > 10
        assert stack.processes["goalecho"].poll() is None
    time.sleep(0.2)
    assert not (pids & {p.pid for p in psutil.process_iter()}), "service processes left behind"
    assert _descendants() <= before | set()


def test_launcher_restarts_a_dead_service():
    deployment = DeploymentConfig(robot="r1", scan="s1")
    with Stack(deployment, [ServiceSpec("stack_services:GoalEcho")], restart=True, extra_env=ENV) as stack:
        first = stack.processes["goalecho"]
        first.kill()
        deadline = time.monotonic() + 10
        while stack.processes["goalecho"] is first and time.monotonic() < deadline:
            time.sleep(0.1)
        assert stack.restarts.get("goalecho") == 1
        assert stack.processes["goalecho"].poll() is None


def _wait_for(condition, timeout_s: float = 15.0) -> float:
    """Seconds until ``condition()`` held (AssertionError after ``timeout_s``)."""
    started = time.monotonic()
    while not condition():
        assert time.monotonic() - started < timeout_s, "timed out"
        time.sleep(0.02)
    return time.monotonic() - started


def test_restarts_back_off_and_stop_when_the_budget_is_spent():
    policy = RestartPolicy(max_restarts=2, window_s=60.0, backoff_s=0.5)
    with Stack(DeploymentConfig(robot="r1", scan="s1"), [ServiceSpec("stack_services:GoalEcho")], policy=policy,
               extra_env=ENV) as stack:
        delays = []
        for _ in range(2):
            before = stack.processes["goalecho"]
            before.kill()
            before.wait()
            died = time.monotonic()
            _wait_for(lambda: stack.processes["goalecho"] is not before)  # noqa: B023
            delays.append(time.monotonic() - died)
        assert 0.5 <= delays[0] < 1.2 and 1.0 <= delays[1] < 1.7, delays  # 0.5 s, then doubled
        stack.processes["goalecho"].kill()
        _wait_for(lambda: "goalecho" in stack.failures)
        assert stack.failures["goalecho"].endswith("after 2 restarts within 60 s: not restarted again")
        time.sleep(1.5)
        assert stack.restarts["goalecho"] == 2 and stack.processes["goalecho"].poll() is not None


def test_a_frozen_service_is_killed_and_restarted_when_its_health_stops():
    deployment = DeploymentConfig(robot="r1", scan="s1", health_period_s=0.2)
    policy = RestartPolicy(health_timeout_s=1.5, backoff_s=0.1)
    with Stack(deployment, [ServiceSpec("stack_services:GoalEcho")], policy=policy, extra_env=ENV) as stack:
        frozen = stack.processes["goalecho"]
        time.sleep(1.0)
        assert frozen.poll() is None, "a healthy service was killed"
        frozen.send_signal(signal.SIGSTOP)
        assert 1.2 < _wait_for(lambda: stack.processes["goalecho"] is not frozen) < 4.0
        assert frozen.poll() is not None and stack.restarts["goalecho"] == 1
        assert stack.processes["goalecho"].poll() is None


def test_a_restart_that_cannot_be_spawned_is_reported():
    class Unspawnable(Stack):
        def _command(self, spec):
            command = super()._command(spec)
            return ["/nonexistent/python", *command[1:]] if spec.label in self.processes else command

    with Unspawnable(DeploymentConfig(robot="r1", scan="s1"), [ServiceSpec("stack_services:GoalEcho")],
                     policy=RestartPolicy(backoff_s=0.1), extra_env=ENV) as stack:
        stack.processes["goalecho"].kill()
        _wait_for(lambda: "goalecho" in stack.failures)
        assert stack.failures["goalecho"].startswith("could not be spawned again: ")
        assert "/nonexistent/python" in stack.failures["goalecho"]


def test_a_service_that_cannot_start_fails_clearly():
    deployment = DeploymentConfig(robot="r1", scan="s1")
    broken = ServiceSpec("stack_services:GoalEcho", env={"RECOMPOSE__SERVICES": "[1, 2]"})
    with pytest.raises(StackError, match="exited with code"):
        Stack(deployment, [broken], restart=False, extra_env=ENV, start_timeout_s=30).start()


def test_unknown_service_is_rejected_before_anything_starts():
    with pytest.raises(ValueError, match="unknown service 'nonsense'"):
        Stack(DeploymentConfig(), [ServiceSpec("nonsense")]).start()


def test_run_command_rejects_a_bad_config(tmp_path):
    import subprocess

    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: r1\nfusion_typo: 3\n")
    result = subprocess.run([sys.executable, "-m", "services.app.cli", "run", "stack_services:GoalEcho",
                             "--config", str(bad)], capture_output=True, text=True, timeout=60,
                            env={**__import__("os").environ, **ENV})
    assert result.returncode != 0 and "unknown keys ['fusion_typo']" in result.stderr
    np.testing.assert_equal(result.returncode, 2)


def test_latest_queryable_and_raw_subscription():
    deployment = DeploymentConfig(robot="r1", scan="s1")
    with Stack(deployment, [ServiceSpec("stack_services:Latest")], restart=False, extra_env=ENV) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        key = keys.topic("r1", keys.NAV_STATUS)
        replies = list(session.get(key, timeout=5))
        assert replies and replies[0].err is not None  # nothing seen yet: an error reply, not silence
        session.put(keys.topic("r1", "sensor/view"), b"anything")
        time.sleep(0.5)
        session.put(keys.topic("r1", "nav/goal"), b"anything")
        deadline = time.monotonic() + 5
        status = None
        while time.monotonic() < deadline:
            replies = [r for r in session.get(key, timeout=5) if r.ok is not None]
            if replies:
                status = decode(replies[0].ok.payload.to_bytes(), NavStatus)
                if status.iteration == 2:
                    break
            time.sleep(0.1)
        session.close()
        assert status is not None and status.iteration == 2 and status.header.robot == "r1"


def test_sigterm_to_the_owner_of_a_stack_stops_its_services(tmp_path):
    import json
    import os
    import signal
    import subprocess

    owner = subprocess.Popen([sys.executable, str(Path(SUPPORT) / "stack_owner.py")], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, env={**os.environ, **ENV})
    try:
        pids = json.loads(owner.stdout.readline())
        assert set(pids) == {"goalecho"}
        owner.send_signal(signal.SIGTERM)
        code = owner.wait(timeout=15)
        output = owner.stdout.read()
    finally:
        if owner.poll() is None:
            owner.kill()
    assert code == 128 + signal.SIGTERM and "stopped by SIGTERM" in output
    assert not psutil.pid_exists(pids["goalecho"]), "the stack's service outlived its owner"


def test_the_embedded_router_restarts_on_its_endpoint_and_clients_reconnect():
    router = EmbeddedRouter()
    declared = []
    router.on_reopen(declared.append)
    client = open_session(TransportConfig(connect=[router.endpoint]))
    try:
        received = []
        subscriber = router.session.declare_subscriber("chaos/test", lambda s: received.append(s))
        router.restart(down_s=0.5)
        assert declared == [router.session] and router.restarts == 1
        subscriber = router.session.declare_subscriber("chaos/test", lambda s: received.append(s.payload.to_bytes()))
        deadline = time.monotonic() + 15
        while not received and time.monotonic() < deadline:  # the client reconnects by itself
            client.put("chaos/test", b"again")
            time.sleep(0.2)
        assert b"again" in received
        subscriber.undeclare()
    finally:
        client.close()
        router.close()


def test_a_second_robots_services_share_the_stack_under_their_own_deployment():
    """A per-robot service given another robot's deployment runs on the stack's router as that
    robot (its own topics, label and Health), beside the stack's own robot and one shared worker."""
    other = DeploymentConfig(robot="r2", scan="s2", health_period_s=0.3)
    specs = [ServiceSpec("stack_services:GoalEcho"), ServiceSpec("stack_services:GoalEcho", deployment=other),
             ServiceSpec("stack_services:PoolWorker", instance="w0")]
    with Stack(DeploymentConfig(robot="r1", scan="s1", health_period_s=0.3), specs, restart=False,
               extra_env=ENV) as stack:
        assert sorted(stack.processes) == ["goalecho", "goalecho@r2", "testpool-w0"]
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        bus = Bus(session, "r2", "s2")
        for robot in ("r1", "r2"):
            bus.subscribe(keys.topic(robot, keys.NAV_STATUS), robot)
        bus.subscribe(keys.health("goalecho", "r2-0"), "health")
        time.sleep(0.5)
        Publisher(session, keys.topic("r2", keys.NAV_GOAL), "r2", "s2").put(NavGoal(iteration=7))
        answers, health = [], None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (not answers or health is None or health.counters["received"] < 1):
            delivery = bus.inbox.get(timeout=0.5)
            if delivery is None:
                continue
            if delivery.route == "health":
                health = decode(delivery.payload, Health)
            else:
                answers.append((delivery.route, decode(delivery.payload, NavStatus)))
        time.sleep(0.5)
        while (delivery := bus.inbox.get(timeout=0.1)) is not None:
            if delivery.route != "health":
                answers.append((delivery.route, decode(delivery.payload, NavStatus)))
        bus.close()
        assert [(robot, status.iteration, status.header.scan) for robot, status in answers] == [("r2", 7, "s2")]
        assert health is not None and health.counters["received"] == 1
