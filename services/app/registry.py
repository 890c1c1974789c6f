"""Every service of the stack by name (docs/architecture.md): what ``recompose run NAME`` starts.

A target may also be given as ``package.module:Class`` (any :class:`common.runtime.Service`
subclass), which is how tests and users run services of their own in the same stack.
"""

from __future__ import annotations

import importlib

from common.extras import missing_extra
from common.runtime import Service

SERVICES: dict[str, str] = {
    "capture": "services.capture.service:CaptureService",
    "fusion": "services.fusion.service:FusionService",
    "segmentation": "services.segmentation.service:SegmentationService",
    "perception": "services.perception.service:PerceptionService",
    "retrieval": "services.retrieval.service:RetrievalService",
    "planner": "services.planner.service:PlannerService",
    "recorder": "services.recorder.service:RecorderService",
}
"""Service name -> ``module:Class``."""

SERVICE_EXTRAS: dict[str, str] = {"capture": "robot", "fusion": "robot", "perception": "workstation",
                                  "retrieval": "workstation", "segmentation": "workstation",
                                  "planner": "workstation", "recorder": "workstation"}
"""The extra each service's machine installs (capture's simulated body also needs ``sim``)."""

EXPERTS = ("perception", "retrieval", "segmentation")
"""Services that run as shared, scalable RPC worker pools."""


def service_class(target: str) -> type[Service]:
    """The Service class of a registered name or a ``module:Class`` path."""
    path = SERVICES.get(target, target)
    if ":" not in path:
        raise ValueError(f"unknown service {target!r}; known: {', '.join(SERVICES)} (or module:Class)")
    module_name, class_name = path.split(":", 1)
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except ModuleNotFoundError as exc:
        explained = missing_extra(exc, f"recompose run {target}")
        if explained is not None:
            raise explained from exc
        raise ValueError(f"cannot load service {target!r} from {path}: {exc}") from exc
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"cannot load service {target!r} from {path}: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, Service)):
        raise ValueError(f"{path} is not a Service subclass")
    return cls
