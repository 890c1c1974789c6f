"""``recompose bench transport``: frame latency and throughput, RPC round trip and pool scaling.

Setting (issue 2): an embedded router in this process; a publisher process and a subscriber
process exchanging 640x480 RGB-D frames (colour, depth, instance mask) — latency is measured
from the header stamp, taken just before encoding, to the end of decoding in the subscriber —
first paced at 30 Hz, then unpaced (flood). RPC figures use probe workers started by the
launcher with OMP_NUM_THREADS=1: round-trip time of an empty probe, and the throughput of two
workers over one on a fixed single-threaded CPU task of >= 50 ms per request.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable

import numpy as np

from common import keys
from common.codec import decode, encode
from common.config import DeploymentConfig, TransportConfig
from common.messages import InstanceLabel, RGBDFrame
from common.rpc import WorkerPool
from common.rpc_messages import Probe, ProbeReply
from common.runtime import Service, probe_work
from common.transport import Bus, Publisher, open_session
from services.app.launcher import EmbeddedRouter, ServiceSpec, Stack

ROBOT, SCAN = "bench", "bench"
TOPIC = keys.topic(ROBOT, keys.RGBD)


class ProbeWorker(Service):
    """An expert worker that serves only the diagnostic probe (every worker has it)."""

    name = "bench"
    per_robot = False


def _frame(rng: np.random.Generator) -> RGBDFrame:
    height, width = 480, 640
    return RGBDFrame(
        K=np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]]), width=width, height=height,
        color=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
        depth=rng.integers(300, 4500, (height, width), dtype=np.uint16),
        instance_mask=rng.integers(0, 12, (height, width), dtype=np.int32),
        labels=[InstanceLabel(label=i, category="chair", score=0.9) for i in range(1, 12)])


def _subscriber(endpoint: str, expected: int, results: mp.Queue, ready: mp.Event) -> None:
    bus = Bus(open_session(TransportConfig(connect=[endpoint])), ROBOT, SCAN)
    bus.subscribe(TOPIC, "frames", capacity=8)
    ready.set()
    latencies, first, last = [], None, None
    while len(latencies) < expected:
        delivery = bus.inbox.get(timeout=20.0)
        if delivery is None:
            break
        frame = decode(delivery.payload, RGBDFrame)
        now = time.time()
        first = first or now
        last = now
        latencies.append((now - frame.header.stamp) * 1e3)
    results.put((latencies, (last or 0) - (first or 0)))
    bus.close()


def _publisher(endpoint: str, count: int, rate_hz: float, ready: mp.Event) -> None:
    session = open_session(TransportConfig(connect=[endpoint]))
    publisher = Publisher(session, TOPIC, ROBOT, SCAN, large=True)
    ready.wait(20)
    time.sleep(0.5)  # let the subscription reach the router
    frame = _frame(np.random.default_rng(0))
    start = time.perf_counter()
    for index in range(count):
        if rate_hz > 0:
            time.sleep(max(0.0, start + index / rate_hz - time.perf_counter()))
        publisher.put(frame)
    time.sleep(0.5)
    session.close()


def _stream(endpoint: str, count: int, rate_hz: float) -> tuple[np.ndarray, float]:
    context = mp.get_context("spawn")
    results, ready = context.Queue(), context.Event()
    receiver = context.Process(target=_subscriber, args=(endpoint, count, results, ready))
    sender = context.Process(target=_publisher, args=(endpoint, count, rate_hz, ready))
    receiver.start()
    sender.start()
    latencies, span_s = results.get(timeout=120)
    sender.join(30)
    receiver.join(30)
    return np.array(latencies), span_s


def _calibrated_iterations(target_ms: float) -> int:
    trial = 200_000
    started = time.perf_counter()
    probe_work(trial)
    return int(trial * target_ms / ((time.perf_counter() - started) * 1e3))


def _throughput(pool: WorkerPool, requests: int, iterations: int) -> float:
    """Requests per second with two requests in flight per worker (no worker ever idles)."""
    probe = Probe(work_iterations=iterations)
    started = time.perf_counter()
    pool.map("probe", [probe] * requests, ProbeReply, concurrency=2 * len(pool.workers()))
    return requests / (time.perf_counter() - started)


def _with_workers(count: int, fn: Callable[[WorkerPool], float | list[float]]) -> float | list[float]:
    """Run ``fn`` against a pool of ``count`` probe workers started by the launcher."""
    deployment = DeploymentConfig(robot=ROBOT, scan=SCAN)
    workers = [ServiceSpec("services.app.bench.transport:ProbeWorker", instance=f"w{i}") for i in range(count)]
    with Stack(deployment, workers, restart=False, extra_env={"OMP_NUM_THREADS": "1"}) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        pool = WorkerPool(session, "bench", timeout_s=60)
        try:
            pool.wait_for_workers(count, timeout_s=20)
            return fn(pool)
        finally:
            pool.close()
            session.close()


def _round_trips(pool: WorkerPool, count: int) -> list[float]:
    times = []
    for _ in range(count):
        started = time.perf_counter()
        pool.call("probe", Probe(payload=b"x"), ProbeReply)
        times.append((time.perf_counter() - started) * 1e3)
    return times


def _rpc_figures(quick: bool) -> dict[str, float]:
    task_ms = 60.0
    iterations = _calibrated_iterations(task_ms)
    requests, repeats = (8, 1) if quick else (24, 3)
    round_trips = _with_workers(1, lambda pool: _round_trips(pool, 50 if quick else 300))
    singles, doubles = [], []
    for _ in range(repeats):  # interleaved, so drifting machine load affects both alike
        singles.append(_with_workers(1, lambda pool: _throughput(pool, requests, iterations)))
        doubles.append(_with_workers(2, lambda pool: _throughput(pool, requests, iterations)))
    single, double = float(np.median(singles)), float(np.median(doubles))
    return {"rpc_roundtrip_ms_p50": float(np.percentile(round_trips, 50)),
            "rpc_roundtrip_ms_p99": float(np.percentile(round_trips, 99)),
            "rpc_task_ms": task_ms, "rpc_throughput_1_worker_per_s": single,
            "rpc_throughput_2_workers_per_s": double, "rpc_speedup_2_workers": double / single}


def run(quick: bool = False) -> dict[str, float]:
    """Measure and return the transport figures."""
    router = EmbeddedRouter()
    try:
        paced, span_s = _stream(router.endpoint, 60 if quick else 300, 30.0)
        flood, flood_span_s = _stream(router.endpoint, 60 if quick else 300, 0.0)
    finally:
        router.close()
    figures = {
        "frame_bytes": len(encode(_frame(np.random.default_rng(0)))),
        "frame_latency_ms_p50": float(np.percentile(paced, 50)),
        "frame_latency_ms_p99": float(np.percentile(paced, 99)),
        "frames_per_s": (len(paced) - 1) / span_s if span_s > 0 else 0.0,
        "frames_received": len(paced),
        "frame_flood_fps": (len(flood) - 1) / flood_span_s if flood_span_s > 0 else 0.0,
        "frame_flood_latency_ms_p50": float(np.percentile(flood, 50)),
    }
    figures.update(_rpc_figures(quick))
    return figures
