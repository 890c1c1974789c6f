"""Zenoh key expressions of the system (reference: docs/messages.md), built in one place.

Per robot: ``recompose/<robot>/<topic>``; shared expert workers:
``recompose/rpc/<service>/<worker>/<method>`` with liveliness ``recompose/alive/<service>/<worker>``;
per-robot service liveliness ``recompose/<robot>/alive/<service>``; health
``recompose/health/<service>/<instance>``.
"""

from __future__ import annotations

import re

ROOT = "recompose"

RGBD = "sensor/rgbd"
VIEW = "sensor/view"
NAV_GOAL = "nav/goal"
NAV_STATUS = "nav/status"
FUSION_STATE = "fusion/state"
RECOMPOSITION = "recomposition"
INTEREST = "planner/interest"
SCAN_DONE = "scan/done"
LOCALISATION = "localisation/correction"
OPERATOR_COMMAND = "operator/command"
OPERATOR_STATE = "operator/state"
PLANNER_HEARTBEAT = "planner/heartbeat"
CONTROL_TOPICS = frozenset({NAV_GOAL, NAV_STATUS, VIEW, SCAN_DONE, RECOMPOSITION, INTEREST, LOCALISATION,
                            OPERATOR_COMMAND, OPERATOR_STATE})
"""The scan loop's control topics: one lost message stalls the scan, so they go reliably and
ahead of frames (see common.transport.Publisher). The planner's recomposition and interest map
are among them although large: Zenoh keeps order only within one priority, and the recorder must
get the last recomposition before the scan-done that follows it."""

TOPICS = (RGBD, VIEW, NAV_GOAL, NAV_STATUS, FUSION_STATE, LOCALISATION, RECOMPOSITION, INTEREST, SCAN_DONE,
          OPERATOR_COMMAND, OPERATOR_STATE, PLANNER_HEARTBEAT)
"""Every per-robot topic."""

_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")


def check_name(name: str, what: str = "name") -> str:
    """A robot, service, worker or method name: one key chunk of [A-Za-z0-9_.-]."""
    if not isinstance(name, str) or not _CHUNK.match(name):
        raise ValueError(f"{what}: expected a non-empty name of [A-Za-z0-9_.-], got {name!r}")
    return name


def topic(robot: str, name: str) -> str:
    """Key of a per-robot topic, e.g. ``topic("r1", RGBD)`` -> ``recompose/r1/sensor/rgbd``."""
    return f"{ROOT}/{check_name(robot, 'robot')}/{name}"


def robot_alive(robot: str, service: str) -> str:
    """Liveliness token of a per-robot service."""
    return f"{ROOT}/{check_name(robot, 'robot')}/alive/{check_name(service, 'service')}"


def rpc(service: str, worker: str, method: str) -> str:
    """Queryable key of one worker's method."""
    return (f"{ROOT}/rpc/{check_name(service, 'service')}/{check_name(worker, 'worker')}/"
            f"{check_name(method, 'method')}")


def worker_alive(service: str, worker: str) -> str:
    """Liveliness token of one expert worker."""
    return f"{ROOT}/alive/{check_name(service, 'service')}/{check_name(worker, 'worker')}"


def workers_alive(service: str) -> str:
    """Key expression matching the liveliness tokens of all workers of ``service``."""
    return f"{ROOT}/alive/{check_name(service, 'service')}/*"


def schema(service: str, instance: str) -> str:
    """Queryable of one service instance's message schema versions (common.schema)."""
    return f"{ROOT}/schema/{check_name(service, 'service')}/{check_name(instance, 'instance')}"


SCHEMAS = f"{ROOT}/schema/**"
"""Every service instance's schema queryable."""


def worker_of(alive_key: str) -> str:
    """The worker name at the end of a worker liveliness key."""
    return str(alive_key).rsplit("/", 1)[-1]


def health(service: str, instance: str) -> str:
    """Key of a service instance's Health messages."""
    return f"{ROOT}/health/{check_name(service, 'service')}/{check_name(instance, 'instance')}"
