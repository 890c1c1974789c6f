"""Two perception workers over real Zenoh, answering two concurrent callers (and bad requests)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from common.config import DeploymentConfig, TransportConfig
from common.messages import Layout, Wall
from common.rpc import RemoteError, WorkerPool
from common.rpc_messages import GraphObject, ObjectScan, PoseReply, PoseRequest, RelateReply, RelateRequest
from common.transport import open_session
from services.app.launcher import ServiceSpec, Stack

SQUARE = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
ROOM = Layout(floor=SQUARE, walls=[Wall(p0=SQUARE[i], p1=SQUARE[(i + 1) % 4], height=2.5) for i in range(4)])


def scan(object_id: int, centre, seed: int) -> ObjectScan:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.25, 0.25, (600, 3))
    axis = rng.integers(0, 3, 600)
    points[np.arange(600), axis] = np.sign(rng.uniform(-1, 1, 600)) * 0.25
    return ObjectScan(id=object_id, points=(points + centre).astype(np.float32))


@pytest.fixture(scope="module")
def stack():
    deployment = DeploymentConfig(robot="r1", scan="s1",
                                  services={"perception": {"device": "cpu", "torch_threads": 1}})
    with Stack(deployment, [ServiceSpec("perception"), ServiceSpec("perception")], restart=False,
               extra_env={"OMP_NUM_THREADS": "1"}) as running:
        yield running


def caller(stack, robot: str):
    session = open_session(TransportConfig(connect=[stack.router.endpoint]))
    pool = WorkerPool(session, "perception", robot=robot, scan="s1", timeout_s=60)
    assert pool.wait_for_workers(2, timeout_s=20)
    return session, pool


def test_two_workers_answer_two_concurrent_callers(stack):
    outcomes: dict[str, object] = {}

    def robot(name: str, offset: float) -> None:
        session, pool = caller(stack, name)
        try:
            scans = [scan(i, (1 + offset + i, 1, 0.25), seed=i) for i in range(3)]
            poses = pool.call("pose", PoseRequest(objects=scans, preset="classical"), PoseReply)
            objects = [GraphObject(id=r.id, obb=r.obb, feature=r.feature) for r in poses.results]
            related = pool.call("relate", RelateRequest(objects=objects, layout=ROOM), RelateReply)
            outcomes[name] = (poses, related)
        except Exception as exc:  # reported by the assertions below
            outcomes[name] = exc
        finally:
            pool.close()
            session.close()

    threads = [threading.Thread(target=robot, args=(name, offset)) for name, offset in (("r1", 0.0), ("r2", 0.1))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    for name, offset in (("r1", 0.0), ("r2", 0.1)):
        poses, related = outcomes[name]
        assert [r.id for r in poses.results] == [0, 1, 2] and poses.implementation == "classical"
        np.testing.assert_allclose(poses.results[2].obb.center, (3 + offset, 1, 0.25), atol=0.02)
        assert related.object_ids.tolist() == [0, 1, 2] and related.correlation.shape == (3, 3)
        assert len(related.obbs) == 3 and related.support.shape == (3, 2)


def test_a_bad_request_gets_an_error_reply_and_the_worker_lives_on(stack):
    session, pool = caller(stack, "r1")
    try:
        empty = PoseRequest(objects=[ObjectScan(id=1, points=np.zeros((0, 3), np.float32))])
        with pytest.raises(RemoteError, match="bad_request"):
            pool.call("pose", empty, PoseReply)
        with pytest.raises(RemoteError, match="no preset"):
            pool.call("pose", PoseRequest(objects=[scan(1, (1, 1, 0.25), 0)], preset="learned-v9"), PoseReply)
        assert pool.call("pose", PoseRequest(objects=[scan(1, (1, 1, 0.25), 0)]), PoseReply).results[0].id == 1
        assert all(process.poll() is None for process in stack.processes.values())
    finally:
        pool.close()
        session.close()
