"""Transport over real Zenoh sessions on loopback: config, pub/sub across processes, liveliness."""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np
import pytest
import stack_services  # tests/support, on sys.path via conftest
import zenoh

from common import keys
from common.codec import decode
from common.config import RECEIVE_LIMITS, DeploymentConfig, TransportConfig
from common.messages import NavGoal, RGBDFrame, RobotPose
from common.transport import (
    Bus,
    Inbox,
    Publisher,
    SharedMemory,
    alive_now,
    open_session,
    wait_alive,
    zenoh_config,
)


def test_zenoh_config_defaults_are_loopback_without_multicast():
    config = zenoh_config(TransportConfig())
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


def _sizes_taken_in(router, receiver: zenoh.Session, sizes: list[int]) -> list[int]:
    """The sizes of the messages of ``sizes`` (sent in order by another client) that ``receiver``
    took in; closes ``receiver``."""
    sender = open_session(TransportConfig(connect=[router.endpoint]))
    heard: list[int] = []
    receiver.declare_subscriber("limit/test", lambda sample: heard.append(len(sample.payload.to_bytes())))
    time.sleep(0.5)
    try:
        for size in sizes:
            sender.put("limit/test", bytes(size))
        deadline = time.monotonic() + 5
        while not heard and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
    finally:
        sender.close()
        receiver.close()
    return heard


def test_a_message_beyond_the_receive_limit_is_never_taken_in(router):
    assert json.loads(zenoh_config(TransportConfig()).get_json("transport/link/rx/max_message_size")) == \
        256 * 1024 * 1024 + 64 * 1024  # the codec's largest message and framing, not Zenoh's 1 GiB
    small = open_session(TransportConfig(connect=[router.endpoint], max_message_bytes=1 << 20))
    # the 2 MiB message is dropped on the way in, the next one comes
    assert _sizes_taken_in(router, small, [2 << 20, 256 << 10]) == [256 << 10]
    with pytest.raises(ValueError, match="max_message_bytes"):
        zenoh_config(TransportConfig(max_message_bytes=10))


def test_each_role_takes_in_at_most_its_receive_limit(router):
    """A service's session gets its role's limit (RECEIVE_LIMITS, or the config's own), within
    max_message_bytes; the recorder, which takes in everything, keeps max_message_bytes."""
    def rx(transport: TransportConfig, role: str | None) -> int:
        return json.loads(zenoh_config(transport, role).get_json("transport/link/rx/max_message_size"))

    default = TransportConfig()
    assert rx(default, "capture") == 64 << 20 and rx(default, "fusion") == 128 << 20
    assert rx(default, "recorder") == rx(default, None) == default.max_message_bytes
    assert rx(TransportConfig(receive_limits={"capture": 8 << 20}), "capture") == 8 << 20
    assert rx(TransportConfig(max_message_bytes=16 << 20), "fusion") == 16 << 20  # the cap wins
    with pytest.raises(ValueError, match=r"unknown role\(s\) \['captur'\]"):
        zenoh_config(TransportConfig(receive_limits={"captur": 8 << 20}), "capture")
    with pytest.raises(ValueError, match="receive_limits.planner: expected an int >= 1024"):
        zenoh_config(TransportConfig(receive_limits={"planner": 10}), "planner")

    operator = open_session(TransportConfig(connect=[router.endpoint]), role="operator")  # 4 MiB
    assert _sizes_taken_in(router, operator, [5 << 20, 3 << 20]) == [3 << 20]


def test_the_deployment_guide_lists_each_roles_receive_limit():
    guide = (Path(__file__).resolve().parents[2] / "docs" / "deployment.md").read_text()
    rows = {role.strip(): row for row in guide.splitlines() if row.startswith("| ") and "MiB" in row
            for role in row.split("|")[1].split(",")}
    for role, limit in RECEIVE_LIMITS.items():
        assert f"| {limit >> 20} MiB |" in rows[role], f"docs/deployment.md: {role} takes in {limit >> 20} MiB"


def test_zenoh_config_rejects_unknown_mode():
    with pytest.raises(ValueError, match="transport.mode"):
        zenoh_config(TransportConfig(mode="satellite"))


def test_zenoh_config_from_file_with_overrides(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", connect: { endpoints: ["tcp/10.0.0.1:7447"] }, '
                    'listen: { endpoints: ["tcp/10.0.0.2:7447"] }, scouting: { gossip: { enabled: false } } }')
    config = zenoh_config(TransportConfig(zenoh_config=str(path), connect=["tcp/127.0.0.1:9"]))
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]
    peer = zenoh_config(TransportConfig(zenoh_config=str(path), mode="peer", connect=[]))
    assert json.loads(peer.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]


PEER_LISTEN = ["tcp/10.0.0.2:7447"]


@pytest.mark.parametrize("file_text, listen, refusal", [
    ("{}", [], "no listen endpoints"),
    ("{ scouting: { gossip: { enabled: false } } }", ["tcp/0.0.0.0:7447"], "every interface"),
    ("{ scouting: { gossip: { enabled: false } } }", ["tcp/[::]:7447"], "every interface"),
    ("{}", PEER_LISTEN, "gossip must be off"),
    ("{ scouting: { gossip: { enabled: true } } }", PEER_LISTEN, "gossip must be off"),
], ids=["default-listen", "ipv4-any", "ipv6-any", "gossip-default", "gossip-on"])
def test_peer_mode_is_refused_unless_it_listens_where_told_without_gossip(tmp_path, file_text, listen, refusal):
    path = tmp_path / "z.json5"
    path.write_text(file_text)
    with pytest.raises(ValueError, match=refusal):
        zenoh_config(TransportConfig(mode="peer", connect=[], listen=listen, zenoh_config=str(path)))


def test_peer_mode_with_explicit_listen_and_gossip_off_is_accepted(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text("{ scouting: { gossip: { enabled: false } } }")
    config = zenoh_config(TransportConfig(mode="peer", connect=[], listen=PEER_LISTEN, zenoh_config=str(path)))
    assert json.loads(config.get_json("listen/endpoints")) == PEER_LISTEN


def test_a_router_without_listen_endpoints_is_refused():
    with pytest.raises(ValueError, match="no listen endpoints"):
        zenoh_config(TransportConfig(mode="router", connect=[]))


def test_pub_sub_between_two_processes(router, session_factory):
    bus = Bus(session_factory(), "r1", "s1", Inbox(64))
    bus.subscribe(keys.topic("r1", keys.NAV_GOAL), "goal")
    bus.subscribe(keys.topic("r1", keys.RGBD), "frame", capacity=2)
    child = mp.get_context("spawn").Process(target=stack_services.publish_goals, args=(router.endpoint, 20))
    child.start()
    goals, frames = [], []
    deadline = time.monotonic() + 30
    while (len(goals) < 20 or not frames) and time.monotonic() < deadline:
        delivery = bus.inbox.get(timeout=1.0)
        if delivery is None:
            continue
        if delivery.route == "goal":
            goals.append(decode(delivery.payload, NavGoal))
        else:
            frames.append(decode(delivery.payload, RGBDFrame))
    child.join(20)
    assert [g.iteration for g in goals] == list(range(20))
    assert [g.header.seq for g in goals] == list(range(20))
    assert all(g.header.robot == "r1" and g.header.scan == "s1" for g in goals)
    np.testing.assert_array_equal(goals[7].path, np.full((3, 2), 7.0))
    assert goals[7].target == RobotPose(7, -7, 0.5)
    assert frames and frames[0].depth[479, 639] == (480 * 640 - 1) % 65536


def test_liveliness_tokens_appear_and_vanish(session_factory):
    holder, watcher = session_factory(), session_factory()
    token = holder.liveliness().declare_token(keys.robot_alive("r1", "fusion"))
    assert wait_alive(watcher, [keys.robot_alive("r1", "fusion")], timeout_s=5) == set()
    token.undeclare()
    deadline = time.monotonic() + 5
    while alive_now(watcher, keys.robot_alive("r1", "fusion"), 0.3) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive_now(watcher, keys.robot_alive("r1", "fusion"), 0.3)


def test_inbox_back_pressure_blocks_then_releases():
    inbox = Inbox(capacity=1)
    from common.transport import Delivery

    inbox.put(Delivery("a", b"1", 0.0))
    import threading

    done = threading.Event()
    threading.Thread(target=lambda: (inbox.put(Delivery("b", b"2", 0.0)), done.set()), daemon=True).start()
    assert not done.wait(0.3)
    assert inbox.get(timeout=1).route == "a"
    assert done.wait(2)
    assert inbox.get(timeout=1).route == "b"


def test_inbox_offer_never_waits():
    from common.transport import Delivery

    inbox = Inbox(capacity=1)
    assert inbox.offer(Delivery("a", b"1", 0.0)) and not inbox.offer(Delivery("b", b"2", 0.0))  # full: dropped
    assert inbox.get(timeout=1).route == "a" and inbox.get(timeout=0.1) is None
    inbox.close()
    assert not inbox.offer(Delivery("c", b"3", 0.0))


def test_ask_puts_a_queryables_answers_in_the_inbox_and_skips_error_replies(session_factory):
    server, asker = session_factory(), Bus(session_factory(), "r1", "s1")
    good = server.declare_queryable("recompose/r1/scan/done", lambda query: query.reply(query.key_expr, b"end"))
    bad = server.declare_queryable("recompose/r1/fusion/state", lambda query: query.reply_err(b"unavailable"))
    time.sleep(0.5)  # let the queryables reach the router
    asker.ask("recompose/r1/scan/done", "end", timeout_s=2.0)  # returns at once: the answer comes later
    delivery = asker.inbox.get(timeout=5)
    assert (delivery.route, delivery.payload, delivery.key) == ("end", b"end", "recompose/r1/scan/done")
    asker.ask("recompose/r1/fusion/state", "state", timeout_s=1.0)
    assert asker.inbox.get(timeout=1.5) is None
    good.undeclare()
    bad.undeclare()
    asker.close()


def test_control_topics_go_reliably_ahead_of_frames(session_factory):
    session = session_factory()
    settings = {}
    for topic in keys.TOPICS:
        large = topic in (keys.RGBD, keys.FUSION_STATE, keys.RECOMPOSITION, keys.INTEREST)
        publisher = Publisher(session, keys.topic("r1", topic), "r1", "s1", large=large,
                              control=topic in keys.CONTROL_TOPICS)._publisher
        settings[topic] = (publisher.congestion_control, publisher.priority)
        publisher.undeclare()
    block = zenoh.CongestionControl.BLOCK
    # the planner's outputs share one priority, so its last recomposition precedes its scan-done
    for topic in (keys.NAV_GOAL, keys.NAV_STATUS, keys.VIEW, keys.SCAN_DONE, keys.RECOMPOSITION, keys.INTEREST):
        assert settings[topic] == (block, zenoh.Priority.INTERACTIVE_HIGH), topic
    assert settings[keys.RGBD] == settings[keys.FUSION_STATE] == (block, zenoh.Priority.DATA_LOW)
    echo = stack_services.GoalEcho(DeploymentConfig(robot="r1", scan="s1"))  # a service's own publishers
    echo.start(Bus(session, "r1", "s1"))
    try:
        assert echo.status._publisher.priority == zenoh.Priority.INTERACTIVE_HIGH
    finally:
        echo.close()


def _frames_heard(router, receiver: zenoh.Session, shared_memory_bytes: int, count: int = 3) -> list[tuple[bool, int]]:
    """(arrived as shared memory, its depth value) per frame a child process published."""
    heard: list[tuple[bool, int]] = []
    receiver.declare_subscriber(keys.topic("r1", keys.RGBD), lambda sample: heard.append(
        (sample.payload.as_shm() is not None, int(decode(sample.payload.to_bytes(), RGBDFrame).depth[5, 7]))))
    child = mp.get_context("spawn").Process(target=stack_services.publish_frames_from_shared_memory,
                                            args=(router.endpoint, count, shared_memory_bytes))
    child.start()
    child.join(30)
    assert child.exitcode == 0
    return heard


def test_frames_cross_the_router_as_shared_memory_between_local_processes(router, session_factory):
    """A frame published from the pool reaches another process through the router as a reference
    to the publisher's shared memory, not as a copy, and decodes whole."""
    assert _frames_heard(router, session_factory(), 32 << 20) == [(True, 0), (True, 1), (True, 2)]


def test_with_shared_memory_off_frames_arrive_as_copies(router):
    receiver = open_session(TransportConfig(connect=[router.endpoint], shared_memory_bytes=0))
    try:
        assert _frames_heard(router, receiver, 0) == [(False, 0), (False, 1), (False, 2)]
    finally:
        receiver.close()
    assert json.loads(zenoh_config(TransportConfig(shared_memory_bytes=0)).get_json(
        "transport/shared_memory/enabled")) is False
    with pytest.raises(ValueError, match="shared_memory_bytes"):
        zenoh_config(TransportConfig(shared_memory_bytes=-1))


def test_a_payload_the_pool_cannot_take_goes_as_plain_bytes(caplog):
    frame = bytes(3 << 20)
    small_pool = SharedMemory(1 << 20)
    assert small_pool.payload(frame) is frame  # larger than the pool
    pool = SharedMemory(8 << 20)
    held = [pool.payload(frame), pool.payload(frame)]  # a subscriber still holds both buffers
    assert all(isinstance(buffer, zenoh.shm.ZShmMut) for buffer in held)
    assert bytes(held[0]) == frame
    assert pool.payload(frame) is frame  # the pool is full: a copy instead of waiting
    assert pool.payload(b"goal") == b"goal"  # small payloads never use the pool
    impossible = SharedMemory(1 << 45)  # e.g. a container's 64 MiB /dev/shm
    assert impossible.payload(frame) is frame and impossible.payload(frame) is frame
    assert sum("no Zenoh shared memory" in record.message for record in caplog.records) == 1
    for buffer in (small_pool, pool, impossible):
        buffer.close()
