"""The least-privilege ACL of common/acl.py: the table, the generated config, and a real router.

The router runs the config ``recompose certs acl`` writes, with real certificates, on loopback
(which grants nothing by itself). Each row of :data:`MATRIX` is one action by one identity,
checked end to end through the router: allowed ones must work, denied ones must not reach the
other side.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from acl_site import eventually, free_port, make_site

from common import acl, certs
from common.config import DeploymentConfig, TransportConfig
from common.transport import Bus, open_session
from services.app.registry import EXPERTS, SERVICES, service_class

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")

ALLOWED_WAIT_S, DENIED_WAIT_S = 3.0, 0.6
"""How long an allowed action may take to show on the other side; how long a denied one is watched."""


# ---------------------------------------------------------------- the table


def _who(kind: str, key: str) -> set[str]:
    return {role for role, grant in acl.TRAFFIC.items() if key in getattr(grant, kind)}


def test_only_capture_publishes_sensor_data_and_nav_status():
    for topic in ("sensor/rgbd", "sensor/view", "nav/status"):
        assert _who("publishes", f"recompose/*/{topic}") == {"capture"}
    assert _who("publishes", "recompose/*/nav/goal") == {"planner"}


def test_only_experts_serve_rpc_and_hold_worker_tokens():
    for role, grant in acl.TRAFFIC.items():
        expert = role in EXPERTS
        assert any(k.startswith("recompose/rpc/") for k in grant.serves) == expert
        assert any(k.startswith("recompose/alive/") for k in grant.tokens) == expert
        if expert:
            assert grant.serves == (f"recompose/rpc/{role}/**", f"recompose/schema/{role}/*")
            assert grant.tokens == (f"recompose/alive/{role}/*",)


def test_the_recorder_only_reads():
    recorder = acl.TRAFFIC["recorder"]
    assert recorder.publishes == ("recompose/health/recorder/*",)
    # the scan's end and its final recomposition, in case their messages were lost
    assert recorder.queries == ("recompose/*/scan/done", "recompose/*/recomposition")
    assert recorder.serves == ("recompose/schema/recorder/*",)  # its schema versions, nothing else


def test_for_robot_narrows_per_robot_keys_only():
    narrowed = acl.for_robot("robot1")
    assert narrowed["capture"].publishes[0] == "recompose/robot1/sensor/rgbd"
    assert narrowed["planner"].watches == ("recompose/robot1/alive/*", "recompose/alive/perception/*",
                                           "recompose/alive/retrieval/*")
    assert narrowed["perception"] == acl.TRAFFIC["perception"], "expert keys are shared by every robot"
    assert acl.for_robot(None) is acl.TRAFFIC


def test_generated_config_loads_in_zenoh_and_denies_by_default(tmp_path):
    from common.certs import Issued

    issued = [Issued("planner@ws#1", "planner", "ws", 1, "2030-01-01T00:00:00+00:00"),
              Issued("planner@ws#2", "planner", "ws", 2, "2030-01-01T00:00:00+00:00", revoked=True),
              Issued("router@robot#3", "router", "robot", 3, "2030-01-01T00:00:00+00:00")]
    config = acl.router_config(issued, issued[2], ["tls/10.0.0.2:7447"], tmp_path)
    zenoh.Config.from_json5(json.dumps(config))
    control = config["access_control"]
    assert control["default_permission"] == "deny" and control["enabled"]
    assert all("interfaces" not in s for s in control["subjects"]), "no subject may be trusted by interface"
    assert {s["id"]: s["cert_common_names"] for s in control["subjects"]} == {
        "planner": ["planner@ws#1"], "revoked": ["planner@ws#2"]}
    assert config["listen"]["endpoints"] == ["tls/10.0.0.2:7447"]
    with pytest.raises(ValueError, match="tls/"):
        acl.router_config(issued, issued[2], ["tcp/0.0.0.0:7447"], tmp_path)


class _Recorded:
    """A zenoh session (or its liveliness half) that notes (kind, key) of the calls in ``kinds``."""

    def __init__(self, target, log: set, kinds: dict[str, str]):
        self._target, self._log, self._kinds = target, log, kinds

    def __getattr__(self, name):
        attribute = getattr(self._target, name)
        if name == "liveliness":
            return lambda: _Recorded(attribute(), self._log, {"declare_subscriber": "watches", "get": "watches",
                                                              "declare_token": "tokens"})
        if name not in self._kinds:
            return attribute

        def call(key, *args, **kwargs):
            self._log.add((self._kinds[name], str(key)))
            return attribute(key, *args, **kwargs)
        return call


_SESSION_KINDS = {"get": "queries", "declare_subscriber": "subscribes", "declare_queryable": "serves",
                  "put": "publishes", "declare_publisher": "publishes"}


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_everything_a_real_service_declares_is_granted_to_its_role(router, name):
    """Start the real service on a recording session: each key it uses must be in its TRAFFIC row."""
    used: set[tuple[str, str]] = set()
    session = open_session(TransportConfig(connect=[router.endpoint]))
    service = service_class(name)(DeploymentConfig(robot="r1", scan="s1", health_period_s=0.2), None)
    service.start(bus=Bus(_Recorded(session, used, _SESSION_KINDS), "r1", "s1"))
    try:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            service.step(0.05)
    finally:
        service.close()
    grant = acl.TRAFFIC[service.name]
    assert {kind for kind, _ in used} >= {"publishes", "tokens"}
    refused = [(kind, key) for kind, key in sorted(used)
               if not any(zenoh.KeyExpr(granted).includes(zenoh.KeyExpr(key)) for granted in getattr(grant, kind))]
    assert not refused, f"{name} uses keys its ACL row does not grant: {refused}"


# ---------------------------------------------------------------- a real router

_robots = itertools.count()


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    site = make_site(tmp_path_factory.mktemp("ca"))
    sessions: dict[str, zenoh.Session] = {}

    def session(identity: str) -> zenoh.Session:
        if identity not in sessions:
            sessions[identity] = site.open(identity)
        return sessions[identity]

    site.session = session
    yield site
    for opened in sessions.values():
        opened.close()
    site.close()


def check(site, action: str, actor: str, counterpart: str, key: str, allowed: bool) -> bool:
    """Did ``actor``'s ``action`` on ``key`` reach ``counterpart`` (or come from it)?

    A subscription on a key ending in ``**`` is fed with puts on ``sensor/rgbd`` under it.
    """
    wait_s = ALLOWED_WAIT_S if allowed else DENIED_WAIT_S
    entities = []
    try:
        if action in ("put", "subscribe"):
            publisher, listener = (actor, counterpart) if action == "put" else (counterpart, actor)
            received = []
            entities.append(site.session(listener).declare_subscriber(key, received.append))

            def happened():
                site.session(publisher).put(key.replace("**", "sensor/rgbd"), b"x")
                return bool(received)
        elif action in ("serve", "query"):
            server, client = (actor, counterpart) if action == "serve" else (counterpart, actor)
            entities.append(site.session(server).declare_queryable(key, lambda q: q.reply(key, b"ok")))

            def happened():
                return any(r.ok is not None for r in site.session(client).get(key, timeout=0.3))
        elif action in ("token", "watch"):
            holder, watcher = (actor, counterpart) if action == "token" else (counterpart, actor)
            entities.append(site.session(holder).liveliness().declare_token(key))

            def happened():
                return any(r.ok is not None for r in site.session(watcher).liveliness().get(key, timeout=0.3))
        else:
            raise ValueError(action)
        return eventually(happened, wait_s)
    finally:
        for entity in entities:
            entity.undeclare()


ALLOW, DENY = True, False
MATRIX = [
    # action, actor, counterpart, key ({r}: a fresh robot id, {w}: a fresh worker id), allowed
    ("put", "capture", "fusion", "recompose/{r}/sensor/rgbd", ALLOW),
    ("put", "capture", "planner", "recompose/{r}/nav/status", ALLOW),
    ("put", "planner", "capture", "recompose/{r}/nav/goal", ALLOW),
    ("put", "fusion", "planner", "recompose/{r}/fusion/state", ALLOW),
    ("put", "planner", "fusion", "recompose/{r}/sensor/rgbd", DENY),
    ("put", "perception", "planner", "recompose/{r}/nav/status", DENY),
    ("put", "fusion", "capture", "recompose/{r}/nav/goal", DENY),
    ("put", "recorder", "capture", "recompose/{r}/nav/goal", DENY),
    ("put", "revoked-planner", "capture", "recompose/{r}/nav/goal", DENY),
    ("put", "intruder", "capture", "recompose/{r}/nav/goal", DENY),
    ("subscribe", "fusion", "capture", "recompose/{r}/sensor/rgbd", ALLOW),
    ("subscribe", "recorder", "capture", "recompose/{r}/**", ALLOW),
    ("subscribe", "capture", "planner", "recompose/{r}/nav/goal", ALLOW),
    ("subscribe", "perception", "capture", "recompose/{r}/sensor/rgbd", DENY),
    ("subscribe", "intruder", "planner", "recompose/{r}/nav/goal", DENY),
    ("subscribe", "revoked-planner", "fusion", "recompose/{r}/fusion/state", DENY),
    ("serve", "perception", "planner", "recompose/rpc/perception/{w}/pose", ALLOW),
    ("serve", "retrieval", "planner", "recompose/rpc/retrieval/{w}/retrieve", ALLOW),
    ("serve", "fusion", "planner", "recompose/{r}/fusion/state", ALLOW),
    ("serve", "capture", "planner", "recompose/rpc/perception/{w}/pose", DENY),
    ("serve", "recorder", "planner", "recompose/rpc/retrieval/{w}/retrieve", DENY),
    ("serve", "retrieval", "planner", "recompose/rpc/perception/{w}/pose", DENY),
    ("serve", "revoked-perception", "planner", "recompose/rpc/perception/{w}/pose", DENY),
    ("serve", "intruder", "planner", "recompose/rpc/perception/{w}/pose", DENY),
    ("query", "planner", "perception", "recompose/rpc/perception/{w}/pose", ALLOW),
    ("query", "capture", "perception", "recompose/rpc/perception/{w}/pose", DENY),
    ("query", "revoked-planner", "perception", "recompose/rpc/perception/{w}/pose", DENY),
    ("token", "perception", "planner", "recompose/alive/perception/{w}", ALLOW),
    ("token", "capture", "planner", "recompose/{r}/alive/capture", ALLOW),
    ("token", "capture", "planner", "recompose/alive/perception/{w}", DENY),
    ("token", "recorder", "planner", "recompose/alive/retrieval/{w}", DENY),
    ("token", "revoked-perception", "planner", "recompose/alive/perception/{w}", DENY),
    ("token", "intruder", "planner", "recompose/alive/perception/{w}", DENY),
    ("watch", "planner", "perception", "recompose/alive/perception/{w}", ALLOW),
    ("watch", "capture", "perception", "recompose/alive/perception/{w}", DENY),
    ("watch", "fusion", "planner", "recompose/{r}/alive/planner", ALLOW),  # can the planner hear it, after a freeze
    ("watch", "fusion", "capture", "recompose/{r}/alive/capture", DENY),
    ("watch", "intruder", "perception", "recompose/alive/perception/{w}", DENY),
    ("put", "operator", "capture", "recompose/{r}/operator/command", ALLOW),
    ("put", "capture", "operator", "recompose/{r}/operator/state", ALLOW),
    ("put", "operator", "capture", "recompose/{r}/nav/goal", DENY),
    ("put", "intruder", "capture", "recompose/{r}/operator/command", DENY),
    ("put", "recorder", "capture", "recompose/{r}/operator/command", DENY),
    ("put", "planner", "capture", "recompose/{r}/planner/heartbeat", ALLOW),
    ("put", "fusion", "capture", "recompose/{r}/planner/heartbeat", DENY),
    ("put", "capture", "bridge", "{r}/cmd_vel", ALLOW),
    ("put", "bridge", "capture", "{r}/odom", ALLOW),
    ("put", "bridge", "capture", "{r}/e_stop", ALLOW),
    ("put", "planner", "bridge", "{r}/cmd_vel", DENY),
    ("put", "intruder", "bridge", "{r}/cmd_vel", DENY),
    ("put", "bridge", "fusion", "recompose/{r}/sensor/rgbd", DENY),
    ("serve", "bridge", "capture", "{r}/navigate_to_pose/_action/send_goal", ALLOW),
    ("query", "planner", "bridge", "{r}/navigate_to_pose/_action/send_goal", DENY),
    ("subscribe", "viewer", "capture", "recompose/{r}/sensor/rgbd", ALLOW),
    ("subscribe", "viewer", "planner", "recompose/{r}/recomposition", ALLOW),
    ("put", "viewer", "capture", "recompose/{r}/nav/goal", DENY),
    ("put", "viewer", "capture", "recompose/{r}/operator/command", DENY),
    ("serve", "planner", "recorder", "recompose/{r}/scan/done", ALLOW),
    ("query", "recorder", "planner", "recompose/{r}/scan/done", ALLOW),
    ("serve", "capture", "recorder", "recompose/{r}/scan/done", DENY),
    ("serve", "planner", "recorder", "recompose/{r}/recomposition", ALLOW),
    ("query", "recorder", "planner", "recompose/{r}/recomposition", ALLOW),
    ("serve", "fusion", "recorder", "recompose/{r}/recomposition", DENY),
    ("query", "viewer", "planner", "recompose/{r}/recomposition", DENY),
    ("query", "recorder", "fusion", "recompose/{r}/fusion/state", DENY),
    ("query", "viewer", "planner", "recompose/{r}/scan/done", DENY),
]


def _case_id(row) -> str:
    action, actor, _, key, allowed = row
    what = "/".join(chunk for chunk in key.split("/")[1:] if chunk not in ("{r}", "{w}"))
    return f"{actor}-{action}-{what}-{'allow' if allowed else 'deny'}"


@pytest.mark.parametrize("row", MATRIX, ids=[_case_id(r) for r in MATRIX])
def test_matrix_over_loopback(site, row):
    action, actor, counterpart, key, allowed = row
    n = next(_robots)
    key = key.format(r=f"r{n}", w=f"w{n}")
    assert check(site, action, actor, counterpart, key, allowed) == allowed, \
        f"{actor} {action} {key}: expected {'allowed' if allowed else 'denied'}"


def test_the_recorders_one_wildcard_hears_topics_nobody_else_reads(site):
    """A declared publisher sends only where the router told it of a subscriber: the recorder's
    ``recompose/<r>/**`` must be told to the planner, whose recomposition and scan end only it reads."""
    n = next(_robots)
    heard: list[str] = []
    subscriber = site.session("recorder").declare_subscriber(f"recompose/r{n}/**", lambda s: heard.append(str(s.key_expr)))
    published = [("planner", "recomposition"), ("planner", "scan/done"), ("capture", "operator/state")]
    publishers = [site.session(role).declare_publisher(f"recompose/r{n}/{topic}") for role, topic in published]
    try:
        def all_heard() -> bool:
            for publisher in publishers:
                publisher.put(b"x")
            return {f"recompose/r{n}/{topic}" for _, topic in published} <= set(heard)
        assert eventually(all_heard, ALLOWED_WAIT_S)
    finally:
        for entity in (*publishers, subscriber):
            entity.undeclare()
    assert "recompose/*/**" in acl.readers_of(acl.TRAFFIC["planner"])


@pytest.mark.parametrize("identity", [None, "stranger"], ids=["no-certificate", "other-ca"])
def test_a_client_without_a_certificate_of_the_ca_cannot_connect(site, identity):
    config = site.client_config(identity)
    config["connect"]["timeout_ms"] = 500
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(config))).close()


def test_plain_tcp_is_not_served(site):
    endpoint = site.router_endpoint.replace("tls/", "tcp/")
    config = {"mode": "client", "connect": {"endpoints": [endpoint], "timeout_ms": 500},
              "scouting": {"multicast": {"enabled": False}}}
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(config))).close()


def test_the_deny_of_a_revoked_name_beats_a_hand_added_allow(site):
    config = json.loads((site.directory / "robot" / "router.json5").read_text().split("\n", 1)[1])
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config["listen"]["endpoints"] = [endpoint]
    subjects = {s["id"]: s for s in config["access_control"]["subjects"]}
    subjects["planner"]["cert_common_names"] += [n for n in subjects["revoked"]["cert_common_names"]
                                                 if n.startswith("planner@")]
    goals = []
    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))), site.open("capture", endpoint) as capture, \
            site.open("revoked-planner", endpoint) as revoked, site.open("planner", endpoint) as planner:
        capture.declare_subscriber("recompose/r0/nav/goal", lambda s: goals.append(s.payload.to_bytes()))
        assert not eventually(lambda: revoked.put("recompose/r0/nav/goal", b"revoked") or bool(goals),
                              DENIED_WAIT_S * 2)
        assert eventually(lambda: planner.put("recompose/r0/nav/goal", b"live") or bool(goals), ALLOWED_WAIT_S)
        assert set(goals) == {b"live"}


def test_a_revocation_applies_when_the_router_restarts_with_the_regenerated_config(tmp_path):
    site = make_site(tmp_path / "ca")
    capture, fusion, planner = site.open("capture"), site.open("fusion"), site.open("planner")
    goals, frames = [], []
    capture.declare_subscriber("recompose/r0/nav/goal", goals.append)
    fusion.declare_subscriber("recompose/r0/sensor/rgbd", frames.append)
    router = None
    try:
        assert eventually(lambda: planner.put("recompose/r0/nav/goal", b"g") or bool(goals), ALLOWED_WAIT_S)
        certs.revoke(site.directory, "planner@ws")
        config = acl.refresh_router_config(site.directory)
        site.router.close()
        router = zenoh.open(zenoh.Config.from_file(str(config)))
        assert eventually(lambda: capture.put("recompose/r0/sensor/rgbd", b"f") or bool(frames), 10.0), \
            "capture must reconnect to the restarted router and keep its rights"
        goals.clear()
        assert not eventually(lambda: planner.put("recompose/r0/nav/goal", b"g") or bool(goals), DENIED_WAIT_S * 2)
    finally:
        for session in (planner, fusion, capture):
            session.close()
        if router is not None:
            router.close()


# ---------------------------------------------------------------- across a veth pair

SUPPORT = Path(__file__).resolve().parents[1] / "support"
ROOT = Path(__file__).resolve().parents[2]


def _ip(*argv: str) -> None:
    subprocess.run(["ip", *argv], check=True, capture_output=True, timeout=10)


@pytest.fixture
def netns():
    """A network namespace joined to this one by a veth pair: (namespace, host address, its address)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and the ip command to create a network namespace")
    tag = f"{os.getpid() % 100000}"
    namespace, host_side, ns_side = f"rc-acl-{tag}", f"rcacl{tag}a", f"rcacl{tag}b"
    subnet = 100 + os.getpid() % 150
    host_address, ns_address = f"10.200.{subnet}.1", f"10.200.{subnet}.2"
    try:
        _ip("netns", "add", namespace)
    except (subprocess.CalledProcessError, OSError) as exc:
        pytest.skip(f"ip netns is unavailable here: {exc}")
    try:
        _ip("link", "add", host_side, "type", "veth", "peer", "name", ns_side)
        _ip("link", "set", ns_side, "netns", namespace)
        _ip("addr", "add", f"{host_address}/30", "dev", host_side)
        _ip("link", "set", host_side, "up")
        _ip("-n", namespace, "addr", "add", f"{ns_address}/30", "dev", ns_side)
        _ip("-n", namespace, "link", "set", ns_side, "up")
        _ip("-n", namespace, "link", "set", "lo", "up")
        yield namespace, host_address
    finally:
        subprocess.run(["ip", "link", "del", host_side], capture_output=True, timeout=10)
        subprocess.run(["ip", "netns", "del", namespace], capture_output=True, timeout=10)


def test_the_workstation_across_a_veth_pair(netns, tmp_path):
    namespace, host_address = netns
    veth_endpoint = f"tls/{host_address}:{free_port()}"
    site = make_site(tmp_path / "ca", extra_listen=[veth_endpoint])
    robot = "veth"
    capture, fusion = site.open("capture"), site.open("fusion")
    goals, frames, stop = [], [], threading.Event()

    def robot_side() -> None:
        while not stop.is_set():
            capture.put(f"recompose/{robot}/sensor/rgbd", b"frame")
            fusion.put(f"recompose/{robot}/fusion/state", b"state")
            time.sleep(0.05)

    entities = [capture.declare_subscriber(f"recompose/{robot}/nav/goal", lambda s: goals.append(s.payload.to_bytes())),
                fusion.declare_subscriber(f"recompose/{robot}/sensor/rgbd", lambda s: frames.append(s.payload.to_bytes())),
                fusion.declare_queryable(f"recompose/{robot}/fusion/state",
                                         lambda q: q.reply(f"recompose/{robot}/fusion/state", b"state"))]
    publisher = threading.Thread(target=robot_side, daemon=True)
    publisher.start()
    try:
        loopback_port = site.router_endpoint.rsplit(":", 1)[1]
        result = subprocess.run(["ip", "netns", "exec", namespace, sys.executable, str(SUPPORT / "acl_netns_client.py"),
                                 str(site.directory), veth_endpoint, robot, loopback_port],
                                capture_output=True, text=True, timeout=60, cwd=ROOT,
                                env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(SUPPORT)])})
        assert result.returncode == 0, result.stderr[-3000:]
        seen = json.loads(result.stdout.strip().splitlines()[-1])
    finally:
        stop.set()
        publisher.join()
        for entity in entities:
            entity.undeclare()
        capture.close()
        fusion.close()
        site.close()
    assert b"planner" in goals, "the planner's goal must reach capture across the veth pair"
    assert b"intruder" not in goals and b"forged" not in frames
    assert seen == {"planner subscribe fusion/state": True, "perception subscribe sensor/rgbd": False,
                    "planner query fusion/state": True, "perception query fusion/state": False,
                    "no certificate connects": False, "router's loopback port reachable": False}


def test_the_deployment_guide_shows_the_table():
    guide = (ROOT / "docs" / "deployment.md").read_text()
    assert acl.traffic_table() in guide, "docs/deployment.md: paste common.acl.traffic_table() over its table"
