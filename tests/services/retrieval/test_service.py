"""Retrieval workers over real Zenoh: two workers, a batch, a bad request."""

from __future__ import annotations

import numpy as np
import pytest

from common.config import DeploymentConfig, TransportConfig
from common.rpc import RemoteError, WorkerPool
from common.rpc_messages import ObjectScan, RetrievalQuery, RetrieveReply, RetrieveRequest
from common.transport import open_session
from services.app.launcher import ServiceSpec, Stack


def test_workers_answer_over_zenoh(tiny_catalog, tiny_bank, complete_scans, tmp_path):
    deployment = DeploymentConfig(robot="r1", scan="s1", services={"retrieval": {
        "catalog_dir": str(tiny_catalog.root), "cache_dir": str(tmp_path), "weights": "none"}})
    cases = complete_scans(seed=8, prior=True)[:3]
    request = RetrieveRequest(catalog=tiny_catalog.hash, queries=[
        RetrievalQuery(scan=ObjectScan(id=i, points=q.points.astype(np.float32), category_scores=q.category_scores),
                       obb=q.obb) for i, (q, *_) in enumerate(cases)])
    with Stack(deployment, [ServiceSpec("retrieval"), ServiceSpec("retrieval")], restart=False,
               extra_env={"OMP_NUM_THREADS": "1"}) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        pool = WorkerPool(session, "retrieval", robot="r1", scan="s1", timeout_s=60)
        try:
            assert pool.wait_for_workers(2, timeout_s=30)
            replies = pool.map("retrieve", [request, request], RetrieveReply)
            for reply in replies:
                assert reply.implementation == "classical"
                assert [o.cad_id for o in reply.objects] == [model.id for _, model, _, _ in cases]
            with pytest.raises(RemoteError, match="bad_request"):
                pool.call("retrieve", RetrieveRequest(queries=request.queries, catalog="not-this-one"), RetrieveReply)
            assert pool.call("retrieve", request, RetrieveReply).objects[2].id == 2
            assert all(process.poll() is None for process in stack.processes.values())
        finally:
            pool.close()
            session.close()
