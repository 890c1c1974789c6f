"""Waiting for a message on a test's own bus (tests/support, on sys.path via conftest)."""

from __future__ import annotations

import time

from common.codec import decode
from common.transport import Bus


def receive(bus: Bus, route: str, msg_type, accept, timeout_s: float = 30.0):
    """The first ``msg_type`` message on ``route`` that ``accept(msg)`` takes, within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        delivery = bus.inbox.get(timeout=0.5)
        if delivery is not None and delivery.route == route:
            msg = decode(delivery.payload, msg_type)
            if accept(msg):
                return msg
    raise AssertionError(f"no {msg_type.__name__} on {route} within {timeout_s} s")
