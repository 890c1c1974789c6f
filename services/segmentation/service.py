"""The segmentation expert: instance masks of RGB-D frames as an RPC worker pool (issue 14; docs/segmentation.md).

Stateless workers that scale out (``per_robot = False``), like perception and retrieval: each
serves ``segment`` (frames + intrinsics -> instance masks with a category distribution and a
score per instance) through a :class:`services.segmentation.worker.SegmentationWorker`,
configured by the deployment's ``services.segmentation`` section (:class:`SegmentationConfig`).
"""

from __future__ import annotations

from common.config import service_config
from common.rpc_messages import SegmentRequest
from common.runtime import Service
from services.segmentation.worker import SegmentationConfig, SegmentationWorker

__all__ = ["SegmentationConfig", "SegmentationService"]


class SegmentationService(Service):
    """Segment RPC worker."""

    name = "segmentation"
    per_robot = False

    def configure(self) -> None:
        self.worker = SegmentationWorker(service_config(self.deployment, "segmentation", SegmentationConfig))
        self.serve("segment", SegmentRequest, self.worker.segment)
