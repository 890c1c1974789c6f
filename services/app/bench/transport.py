"""``recompose bench transport``: frame latency and throughput, RPC round trip and pool scaling.

Setting (issue 2): an embedded router in this process; a publisher process and a subscriber
process exchanging 640x480 RGB-D frames as capture publishes them (colour and depth; 1.5 MB) —
latency is measured from the header stamp, taken just before encoding, to the end of decoding in
the subscriber — paced at 30 Hz from shared memory (``frame_*``, the services' default), then
the oracle preset's frames, which also carry the simulator's instance mask (2.8 MB,
``frame_masked_*``), then as copies with shared memory off (``frame_copied_*``), then unpaced
(flood), then two robots' streams at 30 Hz at once through the one router (``two_robots_*``). RPC figures use probe workers started by the
launcher with OMP_NUM_THREADS=1: round-trip time of an empty probe, the throughput of two workers
over one on a fixed single-threaded CPU task of >= 50 ms per request, and of two robots' callers
sharing the two workers.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import psutil

from common import keys
from common.codec import decode, encode
from common.config import DeploymentConfig, TransportConfig
from common.messages import InstanceLabel, RGBDFrame
from common.rpc import WorkerPool
from common.rpc_messages import Probe, ProbeReply
from common.runtime import Service, probe_work
from common.transport import Publisher, SharedMemory, open_session
from services.app.launcher import EmbeddedRouter, ServiceSpec, Stack

ROBOT, SCAN = "bench", "bench"


class ProbeWorker(Service):
    """An expert worker that serves only the diagnostic probe (every worker has it)."""

    name = "bench"
    per_robot = False


def _frame(rng: np.random.Generator, masked: bool = False) -> RGBDFrame:
    """A 640x480 frame as capture publishes it; ``masked``: with the instance mask and labels
    that capture adds from the simulator in the oracle preset only."""
    height, width = 480, 640
    frame = RGBDFrame(
        K=np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]]), width=width, height=height,
        color=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
        depth=rng.integers(300, 4500, (height, width), dtype=np.uint16))
    if masked:
        frame.instance_mask = rng.integers(0, 12, (height, width), dtype=np.int32)
        frame.labels = [InstanceLabel(label=i, category="chair", score=0.9) for i in range(1, 12)]
    return frame


@dataclass
class Stream:
    """What one subscriber saw of one publisher's frames."""

    latencies_ms: np.ndarray
    """Stamp (just before encoding) to decoded, per frame received."""
    sent: int
    received: int
    span_s: float
    """First to last frame received."""
    shared: int
    """Frames that arrived as Zenoh shared memory references."""
    rss_growth_mb: float
    """The subscriber's resident memory after the stream less after its first frames."""

    @property
    def lost(self) -> int:
        return self.sent - self.received

    @property
    def fps(self) -> float:
        return (self.received - 1) / self.span_s if self.span_s > 0 else 0.0


def _subscriber(endpoint: str, robot: str, expected: int, shared_memory_bytes: int, results: mp.Queue,
                ready: mp.Event) -> None:
    session = open_session(TransportConfig(connect=[endpoint], shared_memory_bytes=shared_memory_bytes))
    inbox: queue.Queue[tuple[bool, bytes]] = queue.Queue(maxsize=8)  # a service's pump and inbox, in short
    subscriber = session.declare_subscriber(
        keys.topic(robot, keys.RGBD), lambda s: inbox.put((s.payload.as_shm() is not None, s.payload.to_bytes())))
    ready.set()
    latencies, first, last, shared, seqs, rss_start = [], None, None, 0, set(), 0
    process = psutil.Process()
    while len(latencies) < expected:
        try:
            was_shared, payload = inbox.get(timeout=20.0)
        except queue.Empty:
            break
        shared += was_shared
        frame = decode(payload, RGBDFrame)
        now = time.time()
        first = first or now
        last = now
        latencies.append((now - frame.header.stamp) * 1e3)
        seqs.add(frame.header.seq)
        if len(latencies) == min(30, expected):
            rss_start = process.memory_info().rss
    rss_growth = (process.memory_info().rss - rss_start) / 2**20 if rss_start else 0.0
    results.put((robot, latencies, len(seqs), (last or 0) - (first or 0), shared, rss_growth))
    subscriber.undeclare()
    session.close()


def _publisher(endpoint: str, robot: str, count: int, rate_hz: float, shared_memory: bool, masked: bool,
               ready: mp.Event) -> None:
    transport = TransportConfig(connect=[endpoint], shared_memory_bytes=TransportConfig.shared_memory_bytes
                                if shared_memory else 0)
    session = open_session(transport)
    pool = SharedMemory.of(transport) if shared_memory else None
    publisher = Publisher(session, keys.topic(robot, keys.RGBD), robot, SCAN, large=True, shared_memory=pool)
    ready.wait(20)
    time.sleep(0.5)  # let the subscription reach the router
    frame = _frame(np.random.default_rng(0), masked)
    start = time.perf_counter()
    for index in range(count):
        if rate_hz > 0:
            time.sleep(max(0.0, start + index / rate_hz - time.perf_counter()))
        publisher.put(frame)
    time.sleep(0.5)
    session.close()
    if pool is not None:
        pool.close()


def streams(endpoint: str, count: int, rate_hz: float, *, shared_memory: bool = True, masked: bool = False,
            robots: Sequence[str] = (ROBOT,)) -> dict[str, Stream]:
    """Each robot's frames, ``count`` at ``rate_hz`` (0: as fast as they go), from a publisher
    process to a subscriber process through the router at ``endpoint``, all robots at once
    (``masked``: the oracle preset's frames, see :func:`_frame`)."""
    context = mp.get_context("spawn")
    results = context.Queue()
    readies = [context.Event() for _ in robots]  # held here until the children have them
    processes = []
    for robot, ready in zip(robots, readies, strict=True):
        receiving = TransportConfig.shared_memory_bytes if shared_memory else 0
        processes += [context.Process(target=_subscriber, args=(endpoint, robot, count, receiving, results, ready)),
                      context.Process(target=_publisher, args=(endpoint, robot, count, rate_hz, shared_memory, masked, ready))]
    for process in processes:
        process.start()
    seen = {}
    for _ in robots:
        robot, latencies, received, span_s, shared, rss_growth = results.get(timeout=120 + 2 * count / max(rate_hz, 30))
        seen[robot] = Stream(np.array(latencies), count, received, span_s, shared, rss_growth)
    for process in processes:
        process.join(30)
    return seen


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


def _with_workers(count: int, fn: Callable[..., float | list[float]], robots: Sequence[str] = (ROBOT,)
                  ) -> float | list[float]:
    """Run ``fn`` with one pool per robot (all callers of the same ``count`` probe workers
    started by the launcher)."""
    deployment = DeploymentConfig(robot=ROBOT, scan=SCAN)
    workers = [ServiceSpec("services.app.bench.transport:ProbeWorker", instance=f"w{i}") for i in range(count)]
    with Stack(deployment, workers, restart=False, extra_env={"OMP_NUM_THREADS": "1"}) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        pools = [WorkerPool(session, "bench", timeout_s=60, robot=robot, scan=SCAN) for robot in robots]
        try:
            for pool in pools:
                pool.wait_for_workers(count, timeout_s=20)
            return fn(*pools)
        finally:
            for pool in pools:
                pool.close()
            session.close()


def _two_robots_throughput(a: WorkerPool, b: WorkerPool, requests: int, iterations: int) -> float:
    """Requests per second of two robots' callers at once, each keeping every worker busy."""
    started = time.perf_counter()
    with ThreadPoolExecutor(2) as callers:
        for done in [callers.submit(_throughput, pool, requests, iterations) for pool in (a, b)]:
            done.result()
    return 2 * requests / (time.perf_counter() - started)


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
    singles, doubles, two_robots = [], [], []
    for _ in range(repeats):  # interleaved, so drifting machine load affects all alike
        singles.append(_with_workers(1, lambda pool: _throughput(pool, requests, iterations)))
        doubles.append(_with_workers(2, lambda pool: _throughput(pool, requests, iterations)))
        two_robots.append(_with_workers(2, lambda a, b: _two_robots_throughput(a, b, requests, iterations),
                                        robots=("bench-a", "bench-b")))
    single, double = float(np.median(singles)), float(np.median(doubles))
    return {"rpc_roundtrip_ms_p50": float(np.percentile(round_trips, 50)),
            "rpc_roundtrip_ms_p99": float(np.percentile(round_trips, 99)),
            "rpc_task_ms": task_ms, "rpc_throughput_1_worker_per_s": single,
            "rpc_throughput_2_workers_per_s": double, "rpc_speedup_2_workers": double / single,
            "rpc_throughput_2_robots_2_workers_per_s": float(np.median(two_robots))}


def _stream_figures(prefix: str, stream: Stream) -> dict[str, float | int]:
    return {f"{prefix}latency_ms_p50": float(np.percentile(stream.latencies_ms, 50)),
            f"{prefix}latency_ms_p99": float(np.percentile(stream.latencies_ms, 99)),
            f"{prefix}fps": stream.fps, f"{prefix}lost": stream.lost}


def run(quick: bool = False) -> dict[str, float]:
    """Measure and return the transport figures."""
    count = 60 if quick else 300
    router = EmbeddedRouter()
    try:
        shared = streams(router.endpoint, count, 30.0)[ROBOT]
        masked = streams(router.endpoint, count, 30.0, masked=True)[ROBOT]
        copied = streams(router.endpoint, count, 30.0, shared_memory=False)[ROBOT]
        flood = streams(router.endpoint, count, 0.0)[ROBOT]
        two = streams(router.endpoint, count, 30.0, robots=("bench-a", "bench-b"))
    finally:
        router.close()
    figures: dict[str, float] = {
        "frame_bytes": len(encode(_frame(np.random.default_rng(0)))),
        **_stream_figures("frame_", shared), "frames_shared_memory": shared.shared,
        "frame_masked_bytes": len(encode(_frame(np.random.default_rng(0), masked=True))),
        **_stream_figures("frame_masked_", masked),
        **_stream_figures("frame_copied_", copied),
        "frame_flood_fps": flood.fps, "frame_flood_latency_ms_p50": float(np.percentile(flood.latencies_ms, 50)),
    }
    for robot, stream in two.items():
        figures.update(_stream_figures(f"two_robots_{robot.removeprefix('bench-')}_frame_", stream))
    figures.update(_rpc_figures(quick))
    return figures
