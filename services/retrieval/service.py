"""The retrieval expert: ``retrieve`` RPC workers (paper §4.4; docs/architecture.md).

Stateless workers that scale out (``per_robot = False``; ``docker compose up --scale
retrieval=N``): each serves ``retrieve`` (a batch of object clouds with their refined boxes and
category votes -> a placed catalog model per object) through a
:class:`services.retrieval.worker.RetrievalWorker`, configured by the deployment's
``services.retrieval`` section (:class:`RetrievalConfig`).
"""

from __future__ import annotations

from common.config import service_config
from common.rpc_messages import RetrieveRequest
from common.runtime import Service
from services.retrieval.worker import RetrievalConfig, RetrievalWorker

__all__ = ["RetrievalConfig", "RetrievalService"]


class RetrievalService(Service):
    """Retrieve RPC worker."""

    name = "retrieval"
    per_robot = False

    def configure(self) -> None:
        self.worker = RetrievalWorker(service_config(self.deployment, "retrieval", RetrievalConfig))
        self.serve("retrieve", RetrieveRequest, self.worker.retrieve)
