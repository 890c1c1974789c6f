"""RPC to pools of expert workers over Zenoh queries (docs/architecture.md).

Zenoh does not load-balance several queryables on one key, so each worker declares its own key
``recompose/rpc/<service>/<worker>/<method>`` and a liveliness token
``recompose/alive/<service>/<worker>``. A :class:`WorkerPool` tracks live workers through
liveliness, sends each request to the live worker with the fewest requests outstanding from
this caller, and when a worker times out or disappears (Zenoh ends the query as soon as the
worker's session drops; a query that times out ends with Zenoh's own error reply, which is no
:class:`RpcError`) retries on another one, all within the call's one deadline: while untried
workers remain, an attempt gets only its share of the time left, so a hung worker (alive to
liveliness, never answering) costs a fraction of the deadline instead of all of it. A hedged
pool (``hedge_after_s``) does not wait for an attempt to fail: when a worker has not answered in
that long another worker is asked too, and the first reply wins. A worker whose query timed out is
picked last for a few seconds. With no live worker it fails at once with :class:`NoWorkers`. Replies are point-to-point, so callers of different robots share one pool
without seeing each other's traffic. ``cancel`` ends every outstanding call at once with
:class:`RpcCancelled`, so a stopping service does not wait out an expert's timeout.
"""

from __future__ import annotations

import logging
import queue
import random
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import zenoh

from common import keys
from common.codec import Message, MessageError, decode, encode
from common.rpc_messages import RpcError
from common.transport import budget_attachment

log = logging.getLogger(__name__)
R = TypeVar("R", bound=Message)
SUSPECT_S = 5.0
"""How long a worker whose query timed out is picked only when no other worker is free."""


class RpcFailure(RuntimeError):
    """A call that could not be completed."""


class NoWorkers(RpcFailure):
    """No live worker of the service."""


class RpcTimeout(RpcFailure):
    """Every attempt timed out or lost its worker."""


class RpcCancelled(RpcFailure):
    """The pool was cancelled (its service is stopping): the call was abandoned, not retried."""


class RemoteError(RpcFailure):
    """The worker answered with an error (e.g. a bad request); not retried."""

    def __init__(self, error: RpcError):
        super().__init__(f"{error.worker}: {error.code}: {error.detail}")
        self.error = error


def reply_ok(query: zenoh.Query, reply: Message) -> None:
    """Answer a query with a reply message."""
    query.reply(query.key_expr, encode(reply))


def reply_error(query: zenoh.Query, code: str, detail: str, worker: str) -> None:
    """Answer a query with an :class:`RpcError`."""
    query.reply_err(encode(RpcError(code=code, detail=detail[:4000], worker=worker)))


class WorkerPool:
    """The caller side of one expert service's worker pool."""

    def __init__(self, session: zenoh.Session, service: str, *, timeout_s: float = 60.0,
                 attempts: int = 3, hedge_after_s: float | None = None, attempt_timeout_s: float | None = None,
                 robot: str = "", scan: str = ""):
        """``timeout_s``: a call's deadline, all attempts together; ``attempts``: at most this many
        workers asked per call; ``hedge_after_s``: ask another worker too when one has not answered
        within this long (None: only once it failed); ``attempt_timeout_s``: no attempt waits longer."""
        self.service = keys.check_name(service, "service")
        for name, value in (("hedge_after_s", hedge_after_s), ("attempt_timeout_s", attempt_timeout_s)):
            if value is not None and not value > 0:
                raise ValueError(f"{name}: expected a positive number of seconds or None, got {value!r}")
        self.timeout_s, self.attempts = timeout_s, attempts
        self.hedge_after_s, self.attempt_timeout_s = hedge_after_s, attempt_timeout_s
        self._session = session
        self._robot, self._scan = robot, scan
        self._lock = threading.Lock()
        self._live: set[str] = set()
        self._outstanding: dict[str, int] = {}
        self._suspect_until: dict[str, float] = {}
        self._seq = 0
        self._rng = random.Random()
        self._changed = threading.Condition(self._lock)
        self._cancel = zenoh.CancellationToken()
        self._cancelled = threading.Event()  # set before the token: a get the token ends sees it set
        self._subscriber = session.liveliness().declare_subscriber(
            keys.workers_alive(service), self._on_liveliness, history=True)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        # Zenoh callback: bookkeeping only, no Zenoh calls, no blocking.
        worker = keys.worker_of(sample.key_expr)
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(worker)
            else:
                self._live.discard(worker)
            self._changed.notify_all()

    def workers(self) -> list[str]:
        """Names of the live workers."""
        with self._lock:
            return sorted(self._live)

    def wait_for_workers(self, count: int = 1, timeout_s: float = 10.0) -> bool:
        """Block until at least ``count`` workers are live; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while len(self._live) < count:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(remaining)
        return True

    def _pick(self, tried: set[str]) -> tuple[str, int]:
        """The live worker not yet tried that is least suspect, then least loaded (any live one
        when all were tried), and how many untried live workers there were, the one picked included."""
        now = time.monotonic()
        with self._lock:
            if not self._live:
                raise NoWorkers(f"no live {self.service} worker")
            untried = [w for w in self._live if w not in tried]
            fresh = untried or list(self._live)

            def load(worker: str) -> tuple[bool, int]:
                return self._suspect_until.get(worker, 0.0) > now, self._outstanding.get(worker, 0)

            least = min(map(load, fresh))
            worker = self._rng.choice(sorted(w for w in fresh if load(w) == least))
            self._outstanding[worker] = self._outstanding.get(worker, 0) + 1
            return worker, len(untried)

    def _has_untried(self, tried: set[str]) -> bool:
        with self._lock:
            return any(worker not in tried for worker in self._live)

    def _release(self, worker: str) -> None:
        with self._lock:
            self._outstanding[worker] -= 1

    def call(self, method: str, request: Message, reply_type: type[R], *,
             timeout_s: float | None = None) -> R:
        """Send ``request`` to the least-loaded live worker and return its decoded reply, within
        ``timeout_s`` (the pool's by default) for all attempts together.

        An attempt that fails (timed out, lost its worker, passed its deadline) is replaced at once
        by one on another worker; with ``hedge_after_s`` set, an attempt still unanswered after that
        long is joined by one on an untried worker, and the first reply wins.

        Raises NoWorkers (none alive), RemoteError (the worker rejected the request), or
        RpcTimeout (every attempt timed out or lost its worker, or the deadline passed).
        """
        with self._lock:
            self._seq += 1
            seq = self._seq
        call = _Call(self, method, encode(request.stamped(self._robot, self._scan, seq)),
                     time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s))
        call.launch()
        while True:
            self._check_cancelled(method)  # a cancelled get ends without replies
            now = time.monotonic()
            if now >= call.deadline or (not call.in_flight and not call.launch()):
                break
            wait = call.deadline - now
            if call.can_hedge():
                wait = min(wait, max(0.0, call.last_launch + self.hedge_after_s - now))
            try:
                attempt, reply = call.replies.get(timeout=wait)
            except queue.Empty:
                if call.can_hedge() and time.monotonic() >= call.last_launch + self.hedge_after_s:
                    call.launch()
                continue
            worker = call.workers[attempt]
            if reply is None:  # the attempt ended: the next is launched unless another is on its way
                call.ended(attempt)
                continue
            if reply.ok is not None:
                try:
                    return decode(reply.ok.payload.to_bytes(), reply_type)
                except MessageError as exc:
                    raise RpcFailure(f"{worker} sent an invalid {reply_type.__name__}: {exc}") from exc
            error = self._worker_error(reply.err.payload.to_bytes())
            if error is not None and error.code != "deadline":
                raise RemoteError(error)
            call.outcomes[attempt] = (f"passed its deadline ({error.detail})" if error is not None
                                     # Zenoh's own error reply: the query timed out (a hung worker).
                                     else f"ended with {reply.err.payload.to_bytes()[:80]!r}")
            if error is None:
                self._suspect(worker)
        self._check_cancelled(method)
        unanswered = [f"{call.workers[a]} unanswered" for a in range(len(call.workers)) if a not in call.ended_attempts]
        raise RpcTimeout(f"{self.service}.{method} failed after {len(call.workers)} attempt(s) within its "
                         f"deadline: {'; '.join(call.failures + unanswered) or 'no time left'}")

    def _suspect(self, worker: str) -> None:
        """A worker whose query just timed out is picked last for a while (a hung worker stays
        alive to liveliness)."""
        with self._lock:
            self._suspect_until[worker] = time.monotonic() + SUSPECT_S

    def _query(self, worker: str, method: str, payload: bytes, timeout_s: float,
               on_reply: Callable[[zenoh.Reply | None], None]) -> None:
        """Ask ``worker`` in the background: ``on_reply`` gets each reply, then None when the query
        has ended (answered, timed out or cancelled); the worker is released then."""
        def ended() -> None:
            self._release(worker)
            on_reply(None)

        self._session.get(keys.rpc(self.service, worker, method), zenoh.handlers.Callback(on_reply, ended),
                          payload=payload, timeout=timeout_s, cancellation_token=self._cancel,
                          attachment=budget_attachment(timeout_s))

    def cancel(self) -> None:
        """End every outstanding and future call of this pool with :class:`RpcCancelled`."""
        self._cancelled.set()
        self._cancel.cancel()

    def _check_cancelled(self, method: str) -> None:
        if self._cancelled.is_set():
            raise RpcCancelled(f"{self.service}.{method}: cancelled, the caller is stopping")

    @staticmethod
    def _worker_error(payload: bytes) -> RpcError | None:
        """The worker's RpcError in an error reply; None for an error reply that is not one (Zenoh
        answers a timed-out query with its own, e.g. ``b"Timeout"``), which is retried."""
        try:
            return decode(payload, RpcError)
        except MessageError:
            return None

    def map(self, method: str, requests: Sequence[Message], reply_type: type[R], *,
            timeout_s: float | None = None, concurrency: int | None = None) -> list[R]:
        """Call ``method`` for every request concurrently (spreading them over the workers)."""
        if not requests:
            return []
        width = concurrency or max(1, min(len(requests), len(self.workers()) or 1))
        with ThreadPoolExecutor(max_workers=width, thread_name_prefix=f"rpc-{self.service}") as pool:
            futures = [pool.submit(self.call, method, r, reply_type, timeout_s=timeout_s) for r in requests]
            return [f.result() for f in futures]

    def close(self) -> None:
        self._subscriber.undeclare()


class _Call:
    """One call's attempts: the workers asked, the attempts on their way, and their replies."""

    def __init__(self, pool: WorkerPool, method: str, payload: bytes, deadline: float):
        self.pool, self.method, self.payload, self.deadline = pool, method, payload, deadline
        self.replies: queue.Queue[tuple[int, zenoh.Reply | None]] = queue.Queue()
        self.tried: set[str] = set()
        self.workers: list[str] = []
        self.started: list[float] = []
        self.outcomes: dict[int, str] = {}
        self.failures: list[str] = []
        self.ended_attempts: set[int] = set()
        self.in_flight = 0
        self.last_launch = 0.0

    def can_hedge(self) -> bool:
        """Whether another worker may join the attempts on their way."""
        pool = self.pool
        return (pool.hedge_after_s is not None and self.in_flight > 0 and len(self.workers) < pool.attempts
                and pool._has_untried(self.tried))

    def launch(self) -> bool:
        """Start the next attempt; False when none is left (attempts spent or no time left).

        Without hedging an attempt gets only its share of the time left while untried workers
        remain (the last one gets all of it), so a hung worker costs a fraction of the deadline;
        with hedging it keeps all of it, since the next worker does not wait for it."""
        pool = self.pool
        remaining = self.deadline - time.monotonic()
        attempt = len(self.workers)
        if attempt >= pool.attempts or remaining <= 0:
            return False
        worker, untried = pool._pick(self.tried)
        self.tried.add(worker)
        timeout = remaining if pool.hedge_after_s is not None else remaining / max(1, min(pool.attempts - attempt, untried))
        if pool.attempt_timeout_s is not None:
            timeout = min(timeout, pool.attempt_timeout_s)
        self.workers.append(worker)
        self.started.append(time.monotonic())
        self.last_launch = self.started[-1]
        self.in_flight += 1
        try:
            pool._query(worker, self.method, self.payload, timeout,
                        lambda reply: self.replies.put((attempt, reply)))
        except zenoh.ZError:
            pool._check_cancelled(self.method)  # a get on a cancelled token raises ZError
            raise
        return True

    def ended(self, attempt: int) -> None:
        """Attempt ``attempt`` ended without a reply the call could use."""
        self.in_flight -= 1
        self.ended_attempts.add(attempt)
        outcome = self.outcomes.get(attempt, "gave no reply")
        self.failures.append(f"{self.workers[attempt]} {outcome} after {time.monotonic() - self.started[attempt]:.2f} s")
        log.warning("%s.%s: %s", self.pool.service, self.method, self.failures[-1])
