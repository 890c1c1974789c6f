"""RPC to pools of expert workers over Zenoh queries (docs/architecture.md).

Zenoh does not load-balance several queryables on one key, so each worker declares its own key
``recompose/rpc/<service>/<worker>/<method>`` and a liveliness token
``recompose/alive/<service>/<worker>``. A :class:`WorkerPool` tracks live workers through
liveliness, sends each request to the live worker with the fewest requests outstanding from
this caller, and when a worker times out or disappears (Zenoh ends the query as soon as the
worker's session drops; a query that times out ends with Zenoh's own error reply, which is no
:class:`RpcError`) retries on another one, all within the call's one deadline: while untried
workers remain, an attempt gets only its share of the time left, so a hung worker (alive to
liveliness, never answering) costs a fraction of the deadline instead of all of it. With no
live worker it fails at once with :class:`NoWorkers`. Replies are point-to-point, so callers of different robots share one pool
without seeing each other's traffic. ``cancel`` ends every outstanding call at once with
:class:`RpcCancelled`, so a stopping service does not wait out an expert's timeout.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import zenoh

from common import keys
from common.codec import Message, MessageError, decode, encode
from common.rpc_messages import RpcError
from common.transport import budget_attachment

log = logging.getLogger(__name__)
R = TypeVar("R", bound=Message)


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
                 attempts: int = 3, robot: str = "", scan: str = ""):
        self.service = keys.check_name(service, "service")
        self.timeout_s, self.attempts = timeout_s, attempts
        self._session = session
        self._robot, self._scan = robot, scan
        self._lock = threading.Lock()
        self._live: set[str] = set()
        self._outstanding: dict[str, int] = {}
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
        """The least-loaded live worker not yet tried (any live one when all were), and how many
        untried live workers there were, the one picked included."""
        with self._lock:
            if not self._live:
                raise NoWorkers(f"no live {self.service} worker")
            untried = [w for w in self._live if w not in tried]
            fresh = untried or list(self._live)
            least = min(self._outstanding.get(w, 0) for w in fresh)
            worker = self._rng.choice(sorted(w for w in fresh if self._outstanding.get(w, 0) == least))
            self._outstanding[worker] = self._outstanding.get(worker, 0) + 1
            return worker, len(untried)

    def _release(self, worker: str) -> None:
        with self._lock:
            self._outstanding[worker] -= 1

    def call(self, method: str, request: Message, reply_type: type[R], *,
             timeout_s: float | None = None) -> R:
        """Send ``request`` to the least-loaded live worker and return its decoded reply, within
        ``timeout_s`` (the pool's by default) for all attempts together.

        Raises NoWorkers (none alive), RemoteError (the worker rejected the request), or
        RpcTimeout (every attempt timed out or lost its worker, or the deadline passed).
        """
        with self._lock:
            self._seq += 1
            seq = self._seq
        payload = encode(request.stamped(self._robot, self._scan, seq))
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        tried: set[str] = set()
        failures = []
        for attempt in range(self.attempts):
            self._check_cancelled(method)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            worker, untried = self._pick(tried)
            tried.add(worker)
            # Share the time left with the workers still to try; the last one gets all of it.
            attempt_timeout = remaining / max(1, min(self.attempts - attempt, untried))
            started = time.monotonic()
            try:
                replies = self._session.get(keys.rpc(self.service, worker, method), payload=payload,
                                            timeout=attempt_timeout, cancellation_token=self._cancel,
                                            attachment=budget_attachment(attempt_timeout))
                outcome = "gave no reply"
                for reply in replies:
                    if reply.ok is not None:
                        return decode(reply.ok.payload.to_bytes(), reply_type)
                    error = self._worker_error(reply.err.payload.to_bytes())
                    if error is not None and error.code == "deadline":
                        outcome = f"passed its deadline ({error.detail})"
                        continue
                    if error is not None:
                        raise RemoteError(error)
                    # Zenoh's own error reply: the query timed out (a hung or overloaded worker).
                    outcome = f"ended with {reply.err.payload.to_bytes()[:80]!r}"
            except MessageError as exc:
                raise RpcFailure(f"{worker} sent an invalid {reply_type.__name__}: {exc}") from exc
            except zenoh.ZError:
                self._check_cancelled(method)  # a get on a cancelled token raises ZError
                raise
            finally:
                self._release(worker)
            self._check_cancelled(method)  # a cancelled get ends without replies
            failures.append(f"{worker} {outcome} after {time.monotonic() - started:.2f} s")
            log.warning("%s.%s: %s; retrying", self.service, method, failures[-1])
        raise RpcTimeout(f"{self.service}.{method} failed after {len(failures)} attempt(s) "
                         f"within its deadline: {'; '.join(failures) or 'no time left'}")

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
