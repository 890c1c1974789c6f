"""RPC worker pools over real Zenoh: load sharing, worker loss, fail-fast, robot namespaces."""

from __future__ import annotations

import signal
import threading
import time
from collections import Counter

import pytest

from common.config import DeploymentConfig, TransportConfig
from common.rpc import NoWorkers, RemoteError, RpcCancelled, RpcTimeout, WorkerPool
from common.rpc_messages import Probe, ProbeReply, RetrieveReply
from common.transport import open_session
from services.app.launcher import ServiceSpec, Stack


def _support_path():
    from pathlib import Path

    return str(Path(__file__).resolve().parents[1] / "support")


def _workers(count: int) -> Stack:
    """A started stack of ``count`` probe workers, w0, w1, ..."""
    specs = [ServiceSpec("stack_services:PoolWorker", instance=f"w{i}") for i in range(count)]
    return Stack(DeploymentConfig(robot="r1", scan="s1"), specs, restart=False,
                 extra_env={"PYTHONPATH": _support_path(), "OMP_NUM_THREADS": "1"}).start()


@pytest.fixture(scope="module")
def pool_stack():
    stack = _workers(3)
    yield stack
    stack.stop()


def _pool(stack, robot="r1", **kwargs):
    session = open_session(TransportConfig(connect=[stack.router.endpoint]))
    pool = WorkerPool(session, "testpool", robot=robot, **kwargs)
    assert pool.wait_for_workers(len(stack.pids()), timeout_s=10)
    return session, pool


def test_three_workers_share_requests_and_survive_a_kill(pool_stack):
    session, pool = _pool(pool_stack, timeout_s=20)
    assert pool.workers() == ["w0", "w1", "w2"]
    replies: list[ProbeReply] = []
    lock = threading.Lock()
    victim = pool_stack.processes[pool_stack.specs[1].label]

    def one(i: int) -> None:
        reply = pool.call("probe", Probe(payload=str(i).encode(), work_iterations=20_000), ProbeReply)
        with lock:
            replies.append(reply)
            if len(replies) == 100:
                victim.send_signal(signal.SIGKILL)

    threads = [threading.Thread(target=lambda k=k: [one(i) for i in range(k, 300, 6)]) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    served = Counter(r.worker for r in replies)
    assert len(replies) == 300
    assert sorted(int(r.payload) for r in replies) == list(range(300))
    assert set(served) == {"w0", "w1", "w2"} and all(n > 0 for n in served.values())
    assert "w1" not in pool.workers()
    pool.close()
    session.close()


def test_no_workers_fails_fast(pool_stack):
    session = open_session(TransportConfig(connect=[pool_stack.router.endpoint]))
    pool = WorkerPool(session, "nobody")
    started = time.monotonic()
    with pytest.raises(NoWorkers, match="no live nobody worker"):
        pool.call("probe", Probe(), ProbeReply)
    assert time.monotonic() - started < 1.0
    pool.close()
    session.close()


def test_two_robot_namespaces_share_one_pool(pool_stack):
    (s1, p1), (s2, p2) = _pool(pool_stack, "robotA"), _pool(pool_stack, "robotB")
    results: dict[str, list[bytes]] = {"robotA": [], "robotB": []}

    def run(pool, robot):
        for i in range(40):
            results[robot].append(pool.call("probe", Probe(payload=f"{robot}-{i}".encode()), ProbeReply).payload)

    threads = [threading.Thread(target=run, args=(p1, "robotA")), threading.Thread(target=run, args=(p2, "robotB"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    for robot, payloads in results.items():
        assert payloads == [f"{robot}-{i}".encode() for i in range(40)]
    for pool, session in ((p1, s1), (p2, s2)):
        pool.close()
        session.close()


def test_bad_request_gets_an_error_reply_and_worker_survives(pool_stack):
    session, pool = _pool(pool_stack)
    with pytest.raises(RemoteError, match="unknown message type|expected"):
        pool.call("probe", RetrieveReply(), ProbeReply)  # a valid message of the wrong type
    assert pool.call("probe", Probe(payload=b"ok"), ProbeReply).payload == b"ok"
    pool.close()
    session.close()


def test_a_hung_worker_is_routed_around_within_the_deadline(pool_stack):
    """A SIGSTOPped worker stays alive to liveliness but never answers: Zenoh ends each query to it
    with its own "Timeout" error reply, and the call goes on to a healthy worker in time."""
    session, pool = _pool(pool_stack)
    live = pool.workers()
    assert len(live) >= 2
    hung = pool_stack.processes[next(spec.label for spec in pool_stack.specs if spec.instance == live[0])]
    hung.send_signal(signal.SIGSTOP)
    try:
        took, served = [], []
        for i in range(6):
            started = time.monotonic()
            reply = pool.call("probe", Probe(payload=f"{i}".encode()), ProbeReply, timeout_s=4.0)
            took.append(time.monotonic() - started)
            served.append(reply.worker)
            assert reply.payload == f"{i}".encode()
        assert live[0] not in served
        assert max(took) < 4.5  # the hung worker cost its share of the deadline, never all of it
    finally:
        hung.send_signal(signal.SIGCONT)
        pool.close()
        session.close()


def test_a_worker_stops_work_past_its_callers_deadline():
    """The budget travels with the query: a probe of 10^9 iterations (minutes of work) stops when
    its caller gives up, and the worker then serves the next request at once."""
    stack = _workers(1)
    session, pool = _pool(stack, attempts=1)
    try:
        started = time.monotonic()
        with pytest.raises(RpcTimeout):
            pool.call("probe", Probe(work_iterations=10**9), ProbeReply, timeout_s=1.0)
        assert time.monotonic() - started < 1.5
        time.sleep(0.3)  # the worker notices within 10,000 iterations
        quick = time.monotonic()
        assert pool.call("probe", Probe(payload=b"next"), ProbeReply, timeout_s=3.0).payload == b"next"
        assert time.monotonic() - quick < 1.0, "the worker was still busy with the abandoned request"
        log = (stack.log_dir / f"{stack.specs[0].label}.log").read_text()
        assert "request past its deadline" in log and "method=probe" in log  # the worker stopped, and says so
    finally:
        pool.close()
        session.close()
        stack.stop()


@pytest.fixture()
def two_workers():
    stack = _workers(2)
    yield stack
    stack.stop()


def test_hedged_calls_all_succeed_with_one_of_two_workers_hung(two_workers):
    """Issue 20's criterion: 2 workers, one SIGSTOPped, 100 calls with a 1 s deadline, each attempt
    at most 0.3 s and hedged to the other worker after 0.1 s: all 100 succeed within the deadline,
    every one served by the healthy worker, and no worker is left counted as busy."""
    session, pool = _pool(two_workers, timeout_s=1.0, attempt_timeout_s=0.3, hedge_after_s=0.1)
    hung_label = two_workers.specs[0].label
    two_workers.processes[hung_label].send_signal(signal.SIGSTOP)
    try:
        took, served = [], Counter()
        for i in range(100):
            started = time.monotonic()
            reply = pool.call("probe", Probe(payload=f"{i}".encode()), ProbeReply)
            took.append(time.monotonic() - started)
            assert reply.payload == f"{i}".encode()
            served[reply.worker] += 1
        assert served == {"w1": 100}, served
        assert max(took) < 1.0, f"slowest call {max(took):.3f} s"
        time.sleep(0.5)  # the hung worker's last queries time out (0.3 s) and release it
        assert set(pool._outstanding.values()) <= {0}, pool._outstanding
    finally:
        two_workers.processes[hung_label].send_signal(signal.SIGCONT)
        pool.close()
        session.close()


def test_cancel_ends_a_call_that_waits_on_a_hung_worker(two_workers):
    """A stopping caller does not wait out the deadline: cancel() ends the call at once, and the
    worker it waited on is released."""
    session, pool = _pool(two_workers, timeout_s=30.0, attempts=1)
    for spec in two_workers.specs:
        two_workers.processes[spec.label].send_signal(signal.SIGSTOP)
    try:
        threading.Timer(0.5, pool.cancel).start()
        started = time.monotonic()
        with pytest.raises(RpcCancelled):
            pool.call("probe", Probe(payload=b"x"), ProbeReply)
        assert time.monotonic() - started < 2.0
        time.sleep(0.2)
        assert set(pool._outstanding.values()) <= {0}, pool._outstanding
        with pytest.raises(RpcCancelled):
            pool.call("probe", Probe(payload=b"y"), ProbeReply)
    finally:
        for spec in two_workers.specs:
            two_workers.processes[spec.label].send_signal(signal.SIGCONT)
        pool.close()
        session.close()
