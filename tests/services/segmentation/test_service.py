"""Two segmentation workers over real Zenoh on loopback: batches in order, bad frames, a worker killed mid-request."""

from __future__ import annotations

import dataclasses
import signal
import threading
import time

import numpy as np
import psutil
import pytest

from common.config import DeploymentConfig, TransportConfig
from common.rpc import RemoteError, WorkerPool
from common.rpc_messages import SegmentReply, SegmentRequest
from common.transport import open_session
from services.app.launcher import ServiceSpec, Stack

from .conftest import box_frame, box_region


@pytest.fixture(scope="module")
def stack():
    deployment = DeploymentConfig(robot="r1", scan="s1",
                                  services={"segmentation": {"device": "cpu", "torch_threads": 1}})
    with Stack(deployment, [ServiceSpec("segmentation"), ServiceSpec("segmentation")], restart=False,
               extra_env={"OMP_NUM_THREADS": "1"}) as running:
        yield running


@pytest.fixture
def pool(stack):
    session = open_session(TransportConfig(connect=[stack.router.endpoint]))
    pool = WorkerPool(session, "segmentation", robot="r1", scan="s1", timeout_s=120)
    assert pool.wait_for_workers(2, timeout_s=30)
    yield pool
    pool.close()
    session.close()


def test_a_batch_of_three_frames_gets_three_results_in_order(pool):
    sizes = [(80, 60), (160, 120), (40, 30)]
    reply = pool.call("segment", SegmentRequest(frames=[box_frame(w, h, seed=i) for i, (w, h) in enumerate(sizes)],
                                                preset="classical"), SegmentReply)
    assert reply.implementation == "classical"
    assert [r.instance_mask.shape for r in reply.results] == [(h, w) for w, h in sizes]
    for result, (width, height) in zip(reply.results[:2], sizes[:2], strict=True):
        truth = np.zeros((height, width), bool)
        truth[box_region(width, height)] = True
        (label,) = result.instances
        found = result.instance_mask == label.label
        assert (found & truth).sum() / (found | truth).sum() > 0.9


def test_a_bad_frame_gets_a_bad_request_reply_and_the_worker_answers_the_next(pool, stack):
    frame = dataclasses.replace(box_frame(), K=np.diag([0.0, 50.0, 1.0]))
    for _ in range(2):  # both workers see one, whichever the pool picks
        with pytest.raises(RemoteError, match=r"bad_request: frames\[0\].K: focal lengths must be positive"):
            pool.call("segment", SegmentRequest(frames=[frame]), SegmentReply)
    with pytest.raises(RemoteError, match="bad_request: preset: no preset 'oracle'"):
        pool.call("segment", SegmentRequest(frames=[box_frame()], preset="oracle"), SegmentReply)
    assert len(pool.call("segment", SegmentRequest(frames=[box_frame()]), SegmentReply).results) == 1
    assert all(process.poll() is None for process in stack.processes.values())


def _cpu_s(pid: int) -> float:
    times = psutil.Process(pid).cpu_times()
    return times.user + times.system


def test_a_worker_killed_mid_request_is_retried_on_the_other(pool, stack):
    """Sixteen 640x480 frames keep the classical segmenter busy for seconds: the worker the pool
    picked is killed once it is working on them, and the call completes on the other one."""
    frames = [box_frame(640, 480, seed=i) for i in range(16)]
    outcome: dict[str, object] = {}

    def call() -> None:
        try:
            outcome["reply"] = pool.call("segment", SegmentRequest(frames=frames, preset="classical"), SegmentReply)
        except Exception as exc:  # reported by the assertions below
            outcome["error"] = exc

    thread = threading.Thread(target=call)
    thread.start()
    deadline = time.monotonic() + 30
    picked = []
    while not picked and time.monotonic() < deadline:
        picked = [worker for worker, count in pool._outstanding.items() if count]  # the worker holding the call
        time.sleep(0.01)
    assert picked, "the call never went out"
    victim = stack.processes[next(spec.label for spec in stack.specs if spec.instance == picked[0])]
    before = _cpu_s(victim.pid)
    while _cpu_s(victim.pid) - before < 0.3 and time.monotonic() < deadline:  # it is segmenting
        time.sleep(0.02)
    assert "reply" not in outcome
    victim.send_signal(signal.SIGKILL)
    thread.join(120)
    assert "error" not in outcome, outcome.get("error")
    reply = outcome["reply"]
    assert len(reply.results) == 16 and all(r.instance_mask.shape == (480, 640) for r in reply.results)
    assert victim.poll() is not None and picked[0] not in pool.workers()
