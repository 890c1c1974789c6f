"""The service runtime: lifecycle, the service's own loop, health, and bad-input hygiene.

A service subclasses :class:`Service`, declares its topics and RPC methods in ``configure``,
and keeps its algorithms in plain modules. The runtime then:

- opens the session and declares the service's liveliness (per robot, or as an expert worker);
- runs one loop thread that takes deliveries from the bounded inbox, decodes them (a message
  that fails validation is logged and counted as ``rejected``, never fatal), drops traffic of
  other scans (``stale``), calls the handler (an exception is logged and counted as ``errors``)
  and answers RPC queries (an :class:`RpcError` reply for a bad request, never silence);
- runs timers registered with ``every``;
- publishes :class:`Health` every few seconds (counters, handler latency p50/p99, RSS, PSS);
- stops cleanly when asked (``stop``; SIGTERM/SIGINT through :mod:`common.service_process`):
  outstanding expert calls are cancelled, the current handler finishes, then ``on_stop`` (e.g.
  capture halts the base), undeclare everything and close the session — also when ``configure``
  or ``start`` raised, so no Zenoh thread outlives a failed start;
- lets a :class:`ServiceFatal` raised by a handler or timer end the loop (and the process).

Lifecycle: configure -> start -> run -> stop -> close (Nav2 style).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import psutil

from common import keys, schema
from common.codec import Message, MessageError, decode, encode
from common.config import DeploymentConfig
from common.logs import event
from common.messages import Health, Heartbeat
from common.rpc import RpcCancelled, WorkerPool, reply_error, reply_ok
from common.rpc_messages import Probe, ProbeReply
from common.transport import Bus, Delivery, Publisher, SharedMemory, open_session


class BadRequest(ValueError):
    """Raised by an RPC handler for a request it cannot serve; answered as ``bad_request``."""


class DeadlineExceeded(RuntimeError):
    """The RPC being answered is past its caller's deadline; answered as ``deadline``."""


class ServiceFatal(RuntimeError):
    """Raised by a handler or timer for an error the service cannot survive: it ends the loop, the
    stop path runs and the process exits non-zero (any other handler exception is counted and logged)."""


@dataclass
class _Route:
    kind: str
    """"topic", "raw", "rpc" or "latest"."""
    name: str
    msg_type: type[Message] | None
    handler: Callable[..., Any]
    any_scan: bool = False


def default_worker_id() -> str:
    """A worker id unique across containers and processes: ``<host>-<pid>``."""
    return f"{socket.gethostname()}-{os.getpid()}"


def probe_work(iterations: int, check: Callable[[], None] = lambda: None) -> int:
    """A fixed single-threaded integer loop (the diagnostic probe's CPU task), calling ``check``
    every 10,000 iterations (a deadline stops it)."""
    acc = 0
    for i in range(iterations):
        if i % 10_000 == 0:
            check()
        acc = (acc * 31 + i) % 1_000_003
    return acc


class Service:
    """Base of every recompose service."""

    name: ClassVar[str] = "service"
    per_robot: ClassVar[bool] = True
    """Per-robot services declare ``recompose/<robot>/alive/<name>``; experts are workers."""

    def __init__(self, deployment: DeploymentConfig, instance: str | None = None):
        self.deployment = deployment
        self.robot, self.scan = deployment.robot, deployment.scan
        self.instance = keys.check_name(instance or ("0" if self.per_robot else default_worker_id()),
                                        "instance")
        self.log = logging.getLogger(f"services.{self.name}")
        self.counters: Counter[str] = Counter(received=0, rejected=0, stale=0, errors=0)
        self.bus: Bus | None = None
        self._routes: dict[str, _Route] = {}
        self._timers: list[list[Any]] = []
        self._latencies_ms: deque[float] = deque(maxlen=512)
        self._stop = threading.Event()
        self._started = time.monotonic()
        self._publishers: list[Publisher] = []
        self._beaters: list[threading.Thread] = []
        self._deadline: float | None = None
        """time.monotonic() past which the RPC being answered has no caller waiting (None: none)."""
        self._pools: list[WorkerPool] = []
        self._process = psutil.Process()

    # ------------------------------------------------------------ declarations (in configure)

    def configure(self) -> None:
        """Declare subscriptions, RPC methods, publishers and timers (override)."""

    def on_start(self) -> None:
        """Called once the service is live (override)."""

    def on_stop(self) -> None:
        """Called on shutdown before the session closes; leave hardware safe (override)."""

    def subscribe(self, topic: str, msg_type: type[Message], handler: Callable[[Message], Any], *,
                  capacity: int = 16, keep_latest: bool = False, any_scan: bool = False) -> None:
        """Handle ``msg_type`` messages of this robot's ``topic`` in the service loop."""
        key = keys.topic(self.robot, topic)
        self._routes[key] = _Route("topic", topic, msg_type, handler, any_scan)
        self._require_bus().subscribe(key, key, capacity=capacity, keep_latest=keep_latest)

    def serve(self, method: str, request_type: type[Message], handler: Callable[[Message], Message]) -> None:
        """Answer RPC ``method`` of this worker with ``handler(request) -> reply``."""
        key = keys.rpc(self.name, self.instance, method)
        self._routes[key] = _Route("rpc", method, request_type, handler, any_scan=True)
        self._require_bus().serve(key, key)

    def subscribe_now(self, topic: str, msg_type: type[Message], handler: Callable[[Message], Any], *,
                      any_scan: bool = False) -> None:
        """Handle ``msg_type`` messages of this robot's ``topic`` as they arrive, on Zenoh's thread,
        not in the service loop: for what must act while a loop handler blocks (an e-stop while
        capture drives). ``handler`` must be quick and thread-safe; bad input is counted, logged
        and survived as in the loop (a :class:`ServiceFatal` too: it cannot end the loop from here)."""
        key = keys.topic(self.robot, topic)
        route = f"now:{key}"  # its own route: the loop's inbox never sees these deliveries
        self._routes[route] = _Route("topic", topic, msg_type, handler, any_scan)

        def deliver(sample: Any) -> None:
            try:
                self.dispatch(Delivery(route, sample.payload.to_bytes(), time.monotonic(), key=str(sample.key_expr)))
            except ServiceFatal as exc:  # Zenoh's thread cannot end the loop
                self._failed(exc, f"handler for {topic}")

        self._require_bus().listen(key, deliver)

    def subscribe_raw(self, key_expr: str, handler: Callable[[str, bytes], Any], *,
                      capacity: int = 64) -> None:
        """Hand every payload on ``key_expr`` (any wildcard expression) undecoded to
        ``handler(key, payload)`` in the service loop (for recording)."""
        self._routes[key_expr] = _Route("raw", key_expr, None, handler, any_scan=True)
        self._require_bus().subscribe(key_expr, key_expr, capacity=capacity)

    def serve_latest(self, topic: str, latest: Callable[[], Message | None]) -> None:
        """Answer queries on this robot's ``topic`` with ``latest()`` (e.g. fusion's last state),
        so a restarted service can catch up without waiting for the next publication."""
        key = keys.topic(self.robot, topic)
        self._routes[key] = _Route("latest", topic, None, latest, any_scan=True)
        self._require_bus().serve(key, key, capacity=8)

    def ask_raw(self, topic: str, handler: Callable[[str, bytes], Any], *, timeout_s: float) -> None:
        """Query this robot's ``topic`` (a :meth:`serve_latest` queryable) without waiting; each
        answer is handed undecoded to ``handler(key, payload)`` in the service loop, as
        :meth:`subscribe_raw` hands a sample. For a message whose loss would stall this service
        (the scan's end): call it on a period until the message has come either way."""
        key = keys.topic(self.robot, topic)
        route = f"ask:{key}"  # a route of its own: answers are told apart from subscriptions
        self._routes[route] = _Route("raw", topic, None, handler, any_scan=True)
        self._require_bus().ask(key, route, timeout_s=timeout_s)

    def publisher(self, topic: str, *, large: bool = False) -> Publisher:
        """A publisher on this robot's ``topic``; a control topic (keys.CONTROL_TOPICS) is published
        reliably and ahead of frames."""
        publisher = self._require_bus().publisher(keys.topic(self.robot, topic), large=large,
                                                  control=topic in keys.CONTROL_TOPICS)
        self._publishers.append(publisher)
        return publisher

    def beat(self, topic: str, period_s: float) -> None:
        """Publish a :class:`Heartbeat` on this robot's ``topic`` every ``period_s`` from a thread
        of its own while the service runs: a long handler in the loop must not look like death,
        only a dead or cut-off process may fall silent."""
        publisher = self.publisher(topic)

        def beat_until_stopped() -> None:
            while not self._stop.wait(period_s):
                publisher.put(Heartbeat(period_s=period_s))

        self._beaters.append(threading.Thread(target=beat_until_stopped, name=f"{self.name}-beat", daemon=True))

    def pool(self, service: str, **kwargs: Any) -> WorkerPool:
        """A caller of the ``service`` worker pool, sharing this service's session."""
        pool = WorkerPool(self._require_bus().session, service, robot=self.robot, scan=self.scan, **kwargs)
        self._pools.append(pool)
        if self.stopping:  # asked to stop while configuring
            pool.cancel()
        return pool

    def every(self, period_s: float, fn: Callable[[], Any]) -> None:
        """Call ``fn`` in the service loop every ``period_s`` seconds."""
        self._timers.append([time.monotonic() + period_s, period_s, fn])

    def _require_bus(self) -> Bus:
        if self.bus is None:
            raise RuntimeError("declare topics in configure(), after start() opened the session")
        return self.bus

    # ------------------------------------------------------------ lifecycle

    def start(self, bus: Bus | None = None) -> None:
        """Open the session (or use ``bus``), configure, declare liveliness, go live."""
        transport = self.deployment.transport
        self.bus = bus or Bus(open_session(transport, role=self.name), self.robot, self.scan,
                              shared_memory=SharedMemory.of(transport))
        self.configure()
        if not self.per_robot:
            self.serve("probe", Probe, self._probe)
        self._health = self.bus.publisher(keys.health(self.name, self._health_instance()))
        self.every(self.deployment.health_period_s, self.publish_health)
        self.bus.answer(keys.schema(self.name, self._health_instance()), schema.answer(self.name, self.instance))
        self.bus.alive(keys.robot_alive(self.robot, self.name) if self.per_robot
                       else keys.worker_alive(self.name, self.instance))
        self.on_start()
        for beater in self._beaters:
            beater.start()
        self.publish_health()  # at once: what a restarted service restored or refused is seen before its first period
        event(self.log, logging.INFO, "started", robot=self.robot, scan=self.scan, instance=self.instance)

    def _health_instance(self) -> str:
        return f"{self.robot}-{self.instance}" if self.per_robot else self.instance

    def stop(self) -> None:
        """Ask the loop to end after its current handler, cancelling the expert calls that handler
        may be waiting on (thread- and signal-safe)."""
        self._stop.set()
        for pool in list(self._pools):
            pool.cancel()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def close(self) -> None:
        """Run ``on_stop``, then undeclare everything and close the session."""
        self._stop.set()
        for beater in self._beaters:
            if beater.is_alive():
                beater.join()
        try:
            self.on_stop()
        finally:
            for pool in self._pools:
                pool.close()
            if self.bus is not None:
                self.bus.close()
                self.bus = None
        event(self.log, logging.INFO, "stopped", **dict(self.counters))

    def run_forever(self) -> None:
        """start -> loop until stop() -> close; close also runs when start or the loop raised.

        Signals are not handled here: :func:`common.service_process.run_service` runs this on a
        thread of its own and keeps the main thread free to take them.
        """
        heartbeat = Path(self.deployment.heartbeat_file) if self.deployment.heartbeat_file else None
        beaten = 0.0
        try:
            self.start()
            while not self._stop.is_set():
                self.step(timeout_s=0.5)
                if heartbeat is not None and time.monotonic() - beaten >= 1.0:
                    heartbeat.touch()
                    beaten = time.monotonic()
        finally:
            self.close()

    # ------------------------------------------------------------ the loop

    def step(self, timeout_s: float = 0.1) -> bool:
        """Run due timers and handle at most one delivery; True if one was handled."""
        now = time.monotonic()
        for timer in self._timers:
            if now >= timer[0]:
                timer[0] = now + timer[1]
                self._guarded(timer[2])
        wait = min([t[0] for t in self._timers] + [now + timeout_s]) - time.monotonic()
        delivery = self._require_bus().inbox.get(timeout=max(0.0, wait))
        if delivery is None:
            return False
        self.dispatch(delivery)
        return True

    def _guarded(self, fn: Callable[[], Any]) -> None:
        try:
            fn()
        except ServiceFatal:
            raise
        except Exception as exc:
            self._failed(exc, f"timer {getattr(fn, '__name__', fn)}")

    def _failed(self, exc: Exception, what: str) -> None:
        """Count and log the exception of a handler or timer (the loop goes on); an expert call
        cancelled because the service is stopping is no error."""
        if isinstance(exc, RpcCancelled) and self.stopping:
            event(self.log, logging.INFO, "abandoned, stopping", what=what)
            return
        self.counters["errors"] += 1
        self.log.exception("%s failed", what)

    def dispatch(self, delivery: Delivery) -> None:
        """Decode and handle one delivery (also usable directly in tests, without Zenoh)."""
        route = self._routes.get(delivery.route)
        if route is None:
            return
        self.counters["received"] += 1
        started = time.perf_counter()
        if route.kind in ("raw", "latest"):
            self._dispatch_undecoded(route, delivery)
            self._latencies_ms.append((time.perf_counter() - started) * 1e3)
            return
        try:
            msg = decode(delivery.payload, route.msg_type)
        except MessageError as exc:
            self.counters["rejected"] += 1
            event(self.log, logging.WARNING, "rejected message", route=route.name, error=str(exc))
            if delivery.query is not None:
                reply_error(delivery.query, "bad_request", str(exc), self.instance)
                delivery.query.drop()
            return
        if not route.any_scan and msg.header.scan != self.scan:
            self.counters["stale"] += 1
            return
        if route.kind == "rpc":
            self._answer(route, msg, delivery)
        else:
            try:
                route.handler(msg)
            except ServiceFatal:
                raise
            except Exception as exc:
                self._failed(exc, f"handler for {route.name}")
        self._latencies_ms.append((time.perf_counter() - started) * 1e3)

    def _dispatch_undecoded(self, route: _Route, delivery: Delivery) -> None:
        try:
            if route.kind == "raw":
                route.handler(delivery.key, delivery.payload)
                return
            latest = route.handler()
            if latest is None:
                reply_error(delivery.query, "unavailable", f"no {route.name} yet", self.instance)
            else:
                delivery.query.reply(delivery.query.key_expr, self._stamp(latest))
        except Exception:
            self.counters["errors"] += 1
            self.log.exception("%s handler for %s failed", route.kind, route.name)
        finally:
            if delivery.query is not None:
                delivery.query.drop()

    def _stamp(self, msg: Message) -> bytes:
        if msg.header.robot != self.robot:
            msg.stamped(self.robot, self.scan, msg.header.seq)
        return encode(msg)

    def _answer(self, route: _Route, request: Message, delivery: Delivery) -> None:
        query = delivery.query
        self._deadline = None if delivery.budget_s is None else delivery.received + delivery.budget_s
        try:
            self.check_deadline()  # a request that waited out its caller's budget in the inbox is not worked on
            reply = route.handler(request)
            reply_ok(query, reply)
        except DeadlineExceeded as exc:
            self.counters["expired"] += 1
            event(self.log, logging.WARNING, "request past its deadline", method=route.name, detail=str(exc))
            reply_error(query, "deadline", str(exc), self.instance)
        except BadRequest as exc:
            self.counters["rejected"] += 1
            event(self.log, logging.WARNING, "bad request", method=route.name, error=str(exc))
            reply_error(query, "bad_request", str(exc), self.instance)
        except Exception as exc:
            self.counters["errors"] += 1
            self.log.exception("method %s failed", route.name)
            reply_error(query, "internal", f"{type(exc).__name__}: {exc}", self.instance)
            if isinstance(exc, ServiceFatal):
                raise
        finally:
            self._deadline = None
            query.drop()

    def check_deadline(self) -> None:
        """Raise :class:`DeadlineExceeded` when the RPC being answered is past its caller's deadline
        (its caller has given up): a long handler calls it between steps, so it stops work nobody
        waits for."""
        if self._deadline is not None and time.monotonic() > self._deadline:
            raise DeadlineExceeded(f"{time.monotonic() - self._deadline:.2f} s past the caller's deadline")

    def _probe(self, request: Probe) -> ProbeReply:
        return ProbeReply(payload=request.payload, worker=self.instance,
                          checksum=probe_work(request.work_iterations, self.check_deadline))

    # ------------------------------------------------------------ health

    def health(self) -> Health:
        """The current vital signs."""
        latencies = np.array(self._latencies_ms) if self._latencies_ms else np.zeros(1)
        try:
            memory = self._process.memory_full_info()
            rss, pss = memory.rss, getattr(memory, "pss", memory.rss)
        except (psutil.Error, OSError):
            rss = pss = 0
        published = sum(p.published for p in self._publishers)
        return Health(service=self.name, instance=self.instance,
                      counters={**self.counters, "published": published},
                      latency_ms_p50=float(np.percentile(latencies, 50)),
                      latency_ms_p99=float(np.percentile(latencies, 99)),
                      rss_mb=rss / 2**20, pss_mb=pss / 2**20,
                      uptime_s=time.monotonic() - self._started)

    def publish_health(self) -> None:
        self._health.put(self.health())
