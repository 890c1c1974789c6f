"""The perception expert: pose and relate RPC workers (paper §4.2-4.3; docs/architecture.md).

Stateless workers that scale out (``per_robot = False``): each serves ``pose`` (object clouds ->
amodal OBBs + shape features) and ``relate`` (scene graph with layout -> refined OBBs, the
correlation matrix and the support pairs) through a :class:`services.perception.worker.PerceptionWorker`,
configured by the deployment's ``services.perception`` section (:class:`PerceptionConfig`).
"""

from __future__ import annotations

from common.config import service_config
from common.rpc_messages import PoseRequest, RelateRequest
from common.runtime import Service
from services.perception.worker import PerceptionConfig, PerceptionWorker

__all__ = ["PerceptionConfig", "PerceptionService"]


class PerceptionService(Service):
    """Pose and relate RPC worker."""

    name = "perception"
    per_robot = False

    def configure(self) -> None:
        self.worker = PerceptionWorker(service_config(self.deployment, "perception", PerceptionConfig))
        self.serve("pose", PoseRequest, self.worker.pose)
        self.serve("relate", RelateRequest, self.worker.relate)
