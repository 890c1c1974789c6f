"""The least-privilege ACL of common/acl.py: the table, the generated config, and a real router.

The router runs the config ``recompose certs acl`` writes, with real certificates, on loopback
(which grants nothing by itself). Each row of :data:`MATRIX` is one action by one identity,
checked end to end through the router: allowed ones must work, denied ones must not reach the
other side.
"""

from __future__ import annotations

import itertools
import json
import shutil

import pytest
import zenoh
from acl_site import eventually, make_site

from common import acl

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
        expert = role in ("perception", "retrieval")
        assert any(k.startswith("recompose/rpc/") for k in grant.serves) == expert
        assert any(k.startswith("recompose/alive/") for k in grant.tokens) == expert
        if expert:
            assert grant.serves == (f"recompose/rpc/{role}/**",) and grant.tokens == (f"recompose/alive/{role}/*",)


def test_the_recorder_only_reads():
    recorder = acl.TRAFFIC["recorder"]
    assert recorder.publishes == ("recompose/health/recorder/*",) and not recorder.serves and not recorder.queries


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
    ("watch", "intruder", "perception", "recompose/alive/perception/{w}", DENY),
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
