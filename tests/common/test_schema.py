"""Schema versions exchanged between peers over real Zenoh: conflicts named, unknown types no conflict."""

from __future__ import annotations

import json
import time

from common import keys, schema
from common.codec import REGISTRY
from common.config import DeploymentConfig, TransportConfig
from common.runtime import Service
from common.transport import Bus, open_session


def test_versions_cover_every_message_type():
    versions = schema.versions()
    assert set(versions) == set(REGISTRY) and versions["RGBDFrame"] == 2 and versions["NavStatus"] == 3


def _serve(session, key: str, payload: bytes):
    return session.declare_queryable(key, lambda query: query.reply(key, payload))


def test_a_peer_of_another_version_is_named_and_an_unknown_type_is_no_conflict(router, client):
    ours = schema.versions()
    newer = {**ours, "NavGoal": ours["NavGoal"] + 1, "FutureThing": 1}
    same = {**ours, "FutureThing": 3}
    peer = open_session(TransportConfig(connect=[router.endpoint]))
    served = [_serve(peer, keys.schema("capture", "r1-0"), json.dumps({"versions": newer}).encode()),
              _serve(peer, keys.schema("fusion", "r1-0"), json.dumps({"versions": same}).encode()),
              _serve(peer, keys.schema("recorder", "r1-0"), b"\x93not json")]
    deadline = time.monotonic() + 10
    try:
        found = schema.mismatches(client)
        while len(found) < 2 and time.monotonic() < deadline:  # until the queryables reach the router
            time.sleep(0.2)
            found = schema.mismatches(client)
    finally:
        for queryable in served:
            queryable.undeclare()
        peer.close()
    assert sorted(found) == sorted([
        f"recompose/schema/capture/r1-0: NavGoal v{ours['NavGoal'] + 1} (ours v{ours['NavGoal']})",
        "recompose/schema/recorder/r1-0: unreadable schema answer ('utf-8' codec can't decode byte 0x93 in position 0: "
        "invalid start byte)"])


def test_every_service_answers_with_its_schema(router, client):
    service = Service(DeploymentConfig(robot="r1", scan="s1", transport=TransportConfig(connect=[router.endpoint])))
    service.start(bus=Bus(open_session(TransportConfig(connect=[router.endpoint])), "r1", "s1"))
    deadline = time.monotonic() + 10
    try:
        replies = []
        while not replies and time.monotonic() < deadline:  # until the queryable reaches the router
            replies = [r.ok for r in client.get(keys.schema("service", "r1-0"), timeout=1.0) if r.ok is not None]
    finally:
        service.close()
    (answer,) = replies
    assert json.loads(answer.payload.to_bytes())["versions"] == schema.versions()
    assert schema.mismatches(client) == []
