"""Zenoh sessions, typed publishers and subscribers, liveliness (docs/architecture.md).

Rules this module enforces so services do not have to remember them:

- sessions open from a real zenoh config (file and/or explicit keys), multicast scouting off
  unless asked, explicit endpoints;
- no open doors: a router or peer listens only on endpoints it was given (never zenoh's default
  of every interface), and a peer, which no router's access control covers, must also have gossip
  off and name the interfaces it listens on (:func:`check_listening`);
- received samples never do work inside a Zenoh callback: each subscription has its own Zenoh
  FIFO channel, drained by a pump thread of ours into the service's bounded :class:`Inbox`
  (a full inbox blocks the pump, which back-pressures Zenoh instead of dropping);
- large samples (frames, clouds) are published with congestion control BLOCK, because DROP
  silently loses large fragmented messages, at a low priority, and from Zenoh shared memory
  (:class:`SharedMemory`) so a local subscriber maps them instead of receiving a copy;
- control messages (the scan loop's goals, statuses, views, recompositions and its end: losing
  one stalls the scan) are published reliably, with BLOCK, express and the highest interactive
  priority, so they overtake frames instead of being dropped behind them (large or not: Zenoh
  keeps order only within a priority);
- publishers stamp every message's header (robot, scan, stamp, seq).
"""

from __future__ import annotations

import json
import logging
import math
import queue
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from common.codec import Message, encode
from common.config import RECEIVE_LIMITS, TransportConfig

log = logging.getLogger(__name__)


def receive_limit(transport: TransportConfig, role: str | None) -> int:
    """The largest message a process of ``role`` takes in (None: any process), bytes:
    ``transport.receive_limits`` or :data:`common.config.RECEIVE_LIMITS` for the role, within
    ``transport.max_message_bytes``."""
    from common.acl import ROLES

    unknown = sorted(set(transport.receive_limits) - set(ROLES))
    if unknown:
        raise ValueError(f"transport.receive_limits: unknown role(s) {unknown}, expected some of {list(ROLES)}")
    for name, limit in {"max_message_bytes": transport.max_message_bytes,
                        **{f"receive_limits.{r}": v for r, v in transport.receive_limits.items()}}.items():
        if type(limit) is not int or limit < 1024:
            raise ValueError(f"transport.{name}: expected an int >= 1024, got {limit!r}")
    limits = {**RECEIVE_LIMITS, **transport.receive_limits}
    return min(limits.get(role, transport.max_message_bytes), transport.max_message_bytes)


def zenoh_config(transport: TransportConfig, role: str | None = None) -> zenoh.Config:
    """A ``zenoh.Config`` from a config file (if any) with explicit overrides applied; ``role``:
    the service the session is for, whose receive limit it gets (:func:`receive_limit`)."""
    config = zenoh.Config.from_file(transport.zenoh_config) if transport.zenoh_config else zenoh.Config()
    if transport.mode not in ("client", "peer", "router"):
        raise ValueError(f"transport.mode: expected client, peer or router, got {transport.mode!r}")
    config.insert_json5("mode", json.dumps(transport.mode))
    if transport.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(transport.connect)))
    if transport.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(transport.listen)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(transport.multicast_scouting)))
    if transport.shared_memory_bytes < 0:
        raise ValueError(f"transport.shared_memory_bytes: expected >= 0 (0 = off), got {transport.shared_memory_bytes}")
    if not transport.shared_memory_bytes:
        config.insert_json5("transport/shared_memory/enabled", "false")
    # Zenoh's own optimisation copies every payload over 3 KiB into a 16 MiB pool of each process;
    # only the large messages gain from shared memory, and those come from SharedMemory's pool.
    config.insert_json5("transport/shared_memory/transport_optimization/enabled", "false")
    configured = json.loads(config.get_json("transport/link/rx/max_message_size"))
    config.insert_json5("transport/link/rx/max_message_size", str(min(configured, receive_limit(transport, role))))
    check_listening(config, transport.mode)
    return config


_EVERY_INTERFACE = ("0.0.0.0", "[::]", "::", "")


def check_listening(config: zenoh.Config, mode: str) -> None:
    """Refuse a router or peer config that would listen where nobody said it should.

    Raises ``ValueError`` when the listen endpoints are zenoh's defaults (every interface, plain
    TCP), and for a peer also when an endpoint names every interface or gossip is not off: peers
    talk to each other directly, around the router's access-control list (docs/deployment.md).
    """
    if mode == "client":
        return
    listen = json.loads(config.get_json("listen/endpoints"))
    if not isinstance(listen, list) or not listen:
        raise ValueError(f"transport.mode {mode}: no listen endpoints given, and zenoh's default listens on "
                         "every interface in plain TCP; set transport.listen (RECOMPOSE_LISTEN) or the zenoh "
                         "config's listen/endpoints, e.g. tcp/127.0.0.1:7447")
    if mode != "peer":
        return
    for endpoint in listen:
        address = endpoint.split("/", 1)[-1].split("?", 1)[0].split("#", 1)[0].rsplit(":", 1)[0]
        if address in _EVERY_INTERFACE:
            raise ValueError(f"transport.mode peer: {endpoint!r} listens on every interface; a peer bypasses "
                             "the router's access control, so name the one address it must listen on")
    if json.loads(config.get_json("scouting/gossip/enabled")) is not False:
        raise ValueError("transport.mode peer: gossip must be off (scouting: { gossip: { enabled: false } } in "
                         "the zenoh config), or peers learn of and connect to each other around the router")


def open_session(transport: TransportConfig, retry_s: float = 10.0, role: str | None = None) -> zenoh.Session:
    """Open a session (for a process of ``role``, see :func:`zenoh_config`); a client retries while
    its router is not up yet (for ``retry_s``)."""
    config = zenoh_config(transport, role)
    deadline = time.monotonic() + retry_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                raise ConnectionError(f"cannot open a zenoh session ({transport.mode} -> "
                                      f"{transport.connect}): {exc}") from exc
            time.sleep(0.2)


@dataclass
class Delivery:
    """One received payload waiting in an inbox."""

    route: Any
    """What the receiver registered (a handler, a method name...)."""
    payload: bytes
    received: float
    """time.monotonic() when the pump took it from Zenoh."""
    query: zenoh.Query | None = None
    """The query to answer, for RPC deliveries."""
    key: str = ""
    """The key expression the sample was published on."""
    budget_s: float | None = None
    """For an RPC: the seconds the caller gave it from when it was sent (its attachment,
    :func:`rpc_budget`); None: no deadline."""


class Inbox:
    """The bounded queue between Zenoh pump threads and a service's own loop."""

    def __init__(self, capacity: int = 64):
        self._queue: queue.Queue[Delivery] = queue.Queue(maxsize=capacity)
        self.closed = threading.Event()

    def put(self, delivery: Delivery) -> None:
        """Block until there is room (back-pressure), unless the inbox is closed."""
        while not self.closed.is_set():
            try:
                self._queue.put(delivery, timeout=0.2)
                return
            except queue.Full:
                continue

    def offer(self, delivery: Delivery) -> bool:
        """Queue ``delivery`` if there is room now, without waiting (for Zenoh's own threads,
        which must not block); whether it was queued."""
        if self.closed.is_set():
            return False
        try:
            self._queue.put_nowait(delivery)
        except queue.Full:
            return False
        return True

    def get(self, timeout: float | None) -> Delivery | None:
        """The next delivery, or None after ``timeout`` seconds."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        self.closed.set()


def _pump(channel: Any, inbox: Inbox, route: Any, unwrap: Callable[[Any], Delivery]) -> None:
    while True:
        try:
            item = channel.recv()
        except zenoh.ZError:  # channel closed: the subscription or queryable was undeclared
            return
        try:
            inbox.put(unwrap(item))
        except Exception:  # a malformed sample must not kill the pump
            log.exception("pump for %s dropped a sample", route)


def start_pump(channel: Any, inbox: Inbox, route: Any, unwrap: Callable[[Any], Delivery]) -> threading.Thread:
    """A daemon thread moving items of a Zenoh channel into ``inbox``."""
    thread = threading.Thread(target=_pump, args=(channel, inbox, route, unwrap),
                              name=f"pump-{route}", daemon=True)
    thread.start()
    return thread


class SharedMemory:
    """A pool of Zenoh shared memory that a process's large payloads are published from.

    A payload copied into the pool crosses to subscribers on the same machine, the router
    included, as a reference (Zenoh copies it for a remote one, as for any payload). The pool is
    made on the first payload that needs it; a payload the pool cannot take now (full, or too
    big) goes as plain bytes, as does every payload once the pool could not be made (e.g. a small
    ``/dev/shm``), after one warning."""

    MIN_PAYLOAD_BYTES = 64 * 1024
    """Smaller payloads go as plain bytes: a reference saves nothing on them."""

    def __init__(self, pool_bytes: int):
        self.pool_bytes = pool_bytes
        self._provider: zenoh.shm.ShmProvider | None = None
        self._unavailable = False
        self._lock = threading.Lock()

    @classmethod
    def of(cls, transport: TransportConfig) -> SharedMemory | None:
        """The pool ``transport`` asks for; None when shared memory is off."""
        return cls(transport.shared_memory_bytes) if transport.shared_memory_bytes > 0 else None

    def _pool(self) -> zenoh.shm.ShmProvider | None:
        with self._lock:
            if self._provider is None and not self._unavailable:
                try:
                    self._provider = zenoh.shm.ShmProvider.default_backend(self.pool_bytes)
                except zenoh.ZError as exc:
                    self._unavailable = True
                    log.warning("no Zenoh shared memory of %d bytes (%s): large messages go as copies",
                                self.pool_bytes, exc)
            return self._provider

    def payload(self, data: bytes) -> bytes | zenoh.shm.ZShmMut:
        """``data`` in a shared memory buffer, or ``data`` itself where the pool cannot take it."""
        if len(data) < self.MIN_PAYLOAD_BYTES or len(data) > self.pool_bytes:
            return data
        pool = self._pool()
        if pool is None:
            return data
        try:
            buffer = pool.alloc(len(data), policy=zenoh.shm.GarbageCollect())
        except zenoh.ZError:  # every buffer still held by a subscriber: this one goes as a copy
            return data
        buffer[0:len(data)] = data
        return buffer

    def close(self) -> None:
        """Give the pool back (after the session that published from it has closed)."""
        with self._lock:
            self._provider = None
            self._unavailable = True


class Publisher:
    """A typed publisher: stamps the header and encodes each message."""

    def __init__(self, session: zenoh.Session, key: str, robot: str, scan: str, *, large: bool = False,
                 control: bool = False, shared_memory: SharedMemory | None = None):
        """``control`` (reliable, BLOCK, express, INTERACTIVE_HIGH) wins over ``large`` (BLOCK,
        DATA_LOW); neither: DROP at the default priority. ``shared_memory``: the pool a large
        message is published from."""
        self.key = key
        self._robot, self._scan = robot, scan
        self._shared_memory = shared_memory if large else None
        self._seq = 0
        self._lock = threading.Lock()
        if control:
            self._publisher = session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.INTERACTIVE_HIGH,
                express=True, reliability=zenoh.Reliability.RELIABLE)
        elif large:
            self._publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                        priority=zenoh.Priority.DATA_LOW)
        else:
            self._publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self.published = 0

    def put(self, msg: Message) -> int:
        """Publish ``msg``; returns the sequence number it was given."""
        with self._lock:
            seq = self._seq
            self._seq += 1
        payload = encode(msg.stamped(self._robot, self._scan, seq))
        self._publisher.put(payload if self._shared_memory is None else self._shared_memory.payload(payload))
        self.published += 1
        return seq

    def undeclare(self) -> None:
        self._publisher.undeclare()


class Bus:
    """A service's view of the network: one session, its robot and scan identity, its inbox."""

    def __init__(self, session: zenoh.Session, robot: str, scan: str, inbox: Inbox | None = None, *,
                 shared_memory: SharedMemory | None = None):
        """``shared_memory``: the pool this bus's large messages are published from (None: copies)."""
        self.session = session
        self.robot, self.scan = robot, scan
        self.inbox = inbox or Inbox()
        self.shared_memory = shared_memory
        self._entities: list[Any] = []

    def publisher(self, key: str, *, large: bool = False, control: bool = False) -> Publisher:
        publisher = Publisher(self.session, key, self.robot, self.scan, large=large, control=control,
                              shared_memory=self.shared_memory)
        self._entities.append(publisher)
        return publisher

    def subscribe(self, key: str, route: Any, *, capacity: int = 16, keep_latest: bool = False) -> None:
        """Deliver samples on ``key`` to the inbox tagged with ``route``.

        ``keep_latest`` keeps only the newest ``capacity`` samples (a ring) instead of
        back-pressuring the publisher.
        """
        handler = zenoh.handlers.RingChannel(capacity) if keep_latest else zenoh.handlers.FifoChannel(capacity)
        subscriber = self.session.declare_subscriber(key, handler)
        self._entities.append(subscriber)
        start_pump(subscriber.handler, self.inbox, route,
                   lambda s: Delivery(route, s.payload.to_bytes(), time.monotonic(), key=str(s.key_expr)))

    def listen(self, key: str, callback: Callable[[zenoh.Sample], Any]) -> None:
        """Call ``callback(sample)`` on Zenoh's thread for every sample on ``key`` (no inbox)."""
        self._entities.append(self.session.declare_subscriber(key, callback))

    def serve(self, key: str, route: Any, *, capacity: int = 64) -> None:
        """Deliver queries on ``key`` to the inbox; the receiver must answer ``delivery.query``."""
        queryable = self.session.declare_queryable(key, zenoh.handlers.FifoChannel(capacity))
        self._entities.append(queryable)
        start_pump(queryable.handler, self.inbox, route,
                   lambda q: Delivery(route, q.payload.to_bytes() if q.payload is not None else b"",
                                      time.monotonic(), q, key=str(q.key_expr), budget_s=rpc_budget(q)))

    def ask(self, key: str, route: Any, *, timeout_s: float) -> None:
        """Query ``key`` without waiting for the answer: each reply that is not an error lands in
        the inbox tagged with ``route``, as a sample published on ``key`` would. For catching up on
        what a queryable holds (a :meth:`common.runtime.Service.serve_latest`) from a loop that must
        not block; a reply that finds the inbox full is dropped, so the caller asks again later."""

        def deliver(reply: zenoh.Reply) -> None:  # on Zenoh's thread: no blocking
            if reply.ok is not None:
                self.inbox.offer(Delivery(route, reply.ok.payload.to_bytes(), time.monotonic(),
                                          key=str(reply.ok.key_expr)))

        self.session.get(key, deliver, timeout=timeout_s)

    def answer(self, key: str, payload: bytes) -> None:
        """Answer every query on ``key`` with ``payload``, on Zenoh's thread (a constant answer)."""
        self._entities.append(self.session.declare_queryable(key, lambda query: query.reply(key, payload)))

    def alive(self, key: str) -> zenoh.LivelinessToken:
        """Declare a liveliness token held until close."""
        token = self.session.liveliness().declare_token(key)
        self._entities.append(token)
        return token

    def close(self) -> None:
        """Undeclare everything, stop the pumps and close the session."""
        self.inbox.close()
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # already gone with a closed session
                pass
        self._entities.clear()
        self.session.close()
        if self.shared_memory is not None:
            self.shared_memory.close()


def budget_attachment(budget_s: float) -> bytes:
    """The attachment an RPC query carries: the seconds its caller waits for it (little-endian
    float64). Relative, so robot and workstation need no common clock."""
    return struct.pack("<d", budget_s)


def rpc_budget(query: zenoh.Query) -> float | None:
    """A query's budget (:func:`budget_attachment`); None without one, or with a malformed one."""
    attachment = query.attachment
    if attachment is None:
        return None
    raw = attachment.to_bytes()
    if len(raw) != 8:
        return None
    (budget,) = struct.unpack("<d", raw)
    return budget if math.isfinite(budget) and budget > 0 else None


def alive_now(session: zenoh.Session, key_expr: str, timeout_s: float = 1.0) -> set[str]:
    """Keys of the liveliness tokens currently matching ``key_expr``."""
    replies = session.liveliness().get(key_expr, timeout=timeout_s)
    return {str(r.ok.key_expr) for r in replies if r.ok is not None}


def wait_alive(session: zenoh.Session, keys: list[str], timeout_s: float) -> set[str]:
    """Wait until every key has a liveliness token; returns the ones still missing."""
    deadline = time.monotonic() + timeout_s
    missing = set(keys)
    while missing and time.monotonic() < deadline:
        for key in list(missing):
            if alive_now(session, key, timeout_s=0.5):
                missing.discard(key)
        if missing:
            time.sleep(0.1)
    return missing
