"""Which message schema a process speaks, and finding peers that speak another one.

Every message type has a VERSION (common.codec). A robot and a workstation are not always
upgraded together, and a peer of another version would have its messages rejected one by one,
mid-scan. So every service answers a query on ``recompose/schema/<service>/<instance>`` with its
versions as plain JSON: JSON, not a versioned message, so that any release can read any other's
answer. The planner asks before it starts a scan and refuses to start while a peer differs,
naming the peer and the types.
"""

from __future__ import annotations

import json

import zenoh

from common import keys
from common.codec import REGISTRY

MAX_ANSWER_BYTES = 1 << 16
"""Largest schema answer read, bytes (a few dozen types)."""


def versions() -> dict[str, int]:
    """The version of every message type this process knows."""
    import common.messages  # noqa: F401 - registers the topic messages
    import common.rpc_messages  # noqa: F401 - and the RPC ones

    return {name: cls.VERSION for name, cls in sorted(REGISTRY.items())}


def answer(service: str, instance: str) -> bytes:
    """This process's answer to a schema query."""
    return json.dumps({"service": service, "instance": instance, "versions": versions()}).encode()


def mismatches(session: zenoh.Session, timeout_s: float = 1.0) -> list[str]:
    """One line per peer whose versions differ from ours on a type both know, or whose answer is
    unreadable; types only one side knows are no conflict (nobody sends them to the other)."""
    ours = versions()
    found = []
    for reply in session.get(keys.SCHEMAS, timeout=timeout_s):
        if reply.ok is None:
            continue
        where = str(reply.ok.key_expr)
        raw = reply.ok.payload.to_bytes()
        try:
            if len(raw) > MAX_ANSWER_BYTES:
                raise ValueError(f"{len(raw)} bytes")
            theirs = json.loads(raw)["versions"]
            differing = sorted(f"{name} v{theirs[name]} (ours v{version})" for name, version in ours.items()
                               if name in theirs and theirs[name] != version)
        except (ValueError, KeyError, TypeError) as exc:
            found.append(f"{where}: unreadable schema answer ({exc})")
            continue
        if differing:
            found.append(f"{where}: {', '.join(differing)}")
    return found
