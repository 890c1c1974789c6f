"""The reference page of every key expression and message, generated from the code.

``python -m common.message_docs > docs/messages.md`` writes it; ``tests/common/test_message_docs.py``
fails when the page and the code disagree. Fields, types, shapes and bounds come from the message
dataclasses of :mod:`common.messages` and :mod:`common.rpc_messages` (and the records they hold),
meanings and units from the docstring under each field, key expressions from :mod:`common.keys`,
and the size limits from :mod:`common.codec`. Only who publishes and who listens on each key is
written here by hand (:data:`TOPIC_TRAFFIC`, :data:`RPC_METHODS`); the test checks it against the
services' ``publisher``, ``subscribe`` and ``serve`` calls.
"""

from __future__ import annotations

import dataclasses
import inspect
import sys
import types
import typing
from dataclasses import dataclass
from typing import Any

import numpy as np

from common import codec, keys, messages, obb, rpc_messages
from common.codec import HEADER_KEYS, ArraySpec, Message, ScalarSpec
from common.field_docs import class_docstring, field_docstrings, heading_anchor, module_docstrings, one_line

RECORD_MODULES = (messages, rpc_messages, obb)
"""Modules whose records (nested dataclasses) the page describes, in this order."""


@dataclass(frozen=True)
class Traffic:
    """Who publishes a message type on a per-robot topic, and who listens."""

    topic: str
    """A topic of :data:`common.keys.TOPICS`."""
    message: type[Message]
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    """Services (and ``monitor``, the demo/eval runner's watcher) that decode it."""
    note: str = ""


TOPIC_TRAFFIC = (
    Traffic(keys.RGBD, messages.RGBDFrame, ("capture",), ("fusion",),
            "Every frame of a view (and on the way, when configured); congestion control BLOCK, priority "
            "DATA_LOW."),
    Traffic(keys.VIEW, messages.ViewDone, ("capture",), ("fusion", "monitor"),
            "After the last frame of view k. Control: reliable, BLOCK, express, priority INTERACTIVE_HIGH."),
    Traffic(keys.NAV_GOAL, messages.NavGoal, ("planner",), ("capture", "monitor"),
            "Goal 0 has an empty path: capture where the robot stands. Control (as `sensor/view`)."),
    Traffic(keys.NAV_STATUS, messages.NavStatus, ("capture",), ("planner",),
            "`moving`, then `reached` or `failed`. Control (as `sensor/view`)."),
    Traffic(keys.FUSION_STATE, messages.SceneState, ("fusion",), ("planner",),
            "After view k; congestion control BLOCK, priority DATA_LOW. Also a queryable: a `get` on this key is answered "
            "with the latest SceneState (or an RpcError `unavailable` before the first view)."),
    Traffic(keys.LOCALISATION, messages.LocalisationCorrection, ("fusion",), ("capture", "monitor"),
            "After view k, before its SceneState: capture turns the planner's map-frame goals into odometry-frame ones "
            "with it. Control (as `sensor/view`)."),
    Traffic(keys.RECOMPOSITION, messages.Recomposition, ("planner",), ("capture", "monitor"),
            "After scene state k. Control (as `sensor/view`), although large: it must precede the "
            "`scan/done` that follows it. Capture turns it into RViz markers on a ROS 2 robot. Also a queryable: a "
            "`get` on this key is answered with the latest Recomposition (or an RpcError `unavailable` before the "
            "first); the recorder asks it when a ScanDone came before the scan's final Recomposition."),
    Traffic(keys.INTEREST, messages.Interest, ("planner",), (),
            "After scene state k, for viewers and the recording. Control (as `sensor/view`)."),
    Traffic(keys.SCAN_DONE, messages.ScanDone, ("planner",), ("monitor",),
            "Once; the recorder then writes the scan's outputs. Control (as `sensor/view`)."),
    Traffic(keys.OPERATOR_COMMAND, messages.OperatorCommand, ("operator",), ("capture", "planner"),
            "`recompose scan start|pause|resume|stop`; taken whatever the header's scan id. Control (as "
            "`sensor/view`)."),
    Traffic(keys.OPERATOR_STATE, messages.OperatorState, ("capture",), ("operator",),
            "On every change of the motion gate and in answer to every command. Control (as `sensor/view`)."),
    Traffic(keys.PLANNER_HEARTBEAT, messages.Heartbeat, ("planner",), ("capture",),
            "Every 0.1 s from a thread of the planner's own; capture stops a moving base when they stop "
            "(docs/operator.md). Best effort."),
)
"""The per-robot topics, in scan-loop order. The recorder records all of them."""


@dataclass(frozen=True)
class Method:
    """One RPC method of the expert workers."""

    service: str
    """Expert service, or ``*`` for a method every worker serves."""
    name: str
    request: type[Message]
    reply: type[Message]
    note: str = ""


RPC_METHODS = (
    Method("segmentation", "segment", rpc_messages.SegmentRequest, rpc_messages.SegmentReply,
           "Instance masks with a category distribution and a score per instance, per RGB-D frame (fusion asks)."),
    Method("perception", "pose", rpc_messages.PoseRequest, rpc_messages.PoseReply,
           "Amodal OBB and shape feature per object scan."),
    Method("perception", "relate", rpc_messages.RelateRequest, rpc_messages.RelateReply,
           "Joint refinement of all boxes with their relations and the layout."),
    Method("retrieval", "retrieve", rpc_messages.RetrieveRequest, rpc_messages.RetrieveReply,
           "A placed catalog model per query."),
    Method("*", "probe", rpc_messages.Probe, rpc_messages.ProbeReply,
           "Diagnostics: echo after a fixed CPU-bound loop (benchmarks)."),
)
"""Every RPC method; a worker answers a request it cannot serve with an RpcError reply."""


# ---------------------------------------------------------------- key expressions


def _pattern(key: str, **placeholders: str) -> str:
    """A key built by :mod:`common.keys` with placeholder names turned into ``<name>``."""
    for name, value in placeholders.items():
        key = key.replace(value, f"<{name}>")
    return key


def topic_key(topic: str) -> str:
    return _pattern(keys.topic("ROBOT", topic), robot="ROBOT")


def rpc_key(service: str, method: str) -> str:
    if service == "*":
        return _pattern(keys.rpc("SERVICE", "WORKER", method), service="SERVICE", worker="WORKER")
    return _pattern(keys.rpc(service, "WORKER", method), worker="WORKER")


def _link(cls: type) -> str:
    return f"[{cls.__name__}](#{heading_anchor(cls.__name__)})"


def _keys_section() -> list[str]:
    lines = ["## Key expressions", "",
             "Names in angle brackets are one key chunk of `[A-Za-z0-9_.-]`: `<robot>` the robot id "
             "(the deployment's `robot`), `<service>` a service name, `<worker>` an expert worker id "
             "(`<host>-<pid>` unless given), `<instance>` a service instance.", "",
             "### Per-robot topics", "",
             "| key | message | published by | decoded by | notes |", "|---|---|---|---|---|"]
    for traffic in TOPIC_TRAFFIC:
        lines.append(f"| `{topic_key(traffic.topic)}` | {_link(traffic.message)} | "
                     f"{', '.join(traffic.publishers)} | {', '.join(traffic.subscribers) or '—'} | "
                     f"{traffic.note} |")
    lines += ["", "The recorder subscribes to `" + topic_key("**") + "` and records every message of its "
              "scan. Every service also publishes its vital signs:", "",
              "| key | message | published by | notes |", "|---|---|---|---|",
              f"| `{_pattern(keys.health('SERVICE', 'INSTANCE'), service='SERVICE', instance='INSTANCE')}` | "
              f"{_link(messages.Health)} | every service | Every `health_period_s`; the instance of a "
              "per-robot service is `<robot>-<instance>`, of an expert worker its worker id. |",
              "", "### Expert RPCs", "",
              "Queries (Zenoh `get`) whose payload is the request message; the reply payload is the "
              f"reply message, or an {_link(rpc_messages.RpcError)} sent as a Zenoh error reply.", "",
              "| key | request | reply | notes |", "|---|---|---|---|"]
    for method in RPC_METHODS:
        lines.append(f"| `{rpc_key(method.service, method.name)}` | {_link(method.request)} | "
                     f"{_link(method.reply)} | {method.note} |")
    lines += ["", "### Liveliness tokens", "",
              "Tokens carry no payload; a service holds its token while it runs.", "",
              "| key | declared by |", "|---|---|",
              f"| `{_pattern(keys.robot_alive('ROBOT', 'SERVICE'), robot='ROBOT', service='SERVICE')}` | "
              "each per-robot service (capture, fusion, planner, recorder) |",
              f"| `{_pattern(keys.worker_alive('SERVICE', 'WORKER'), service='SERVICE', worker='WORKER')}` | "
              "each expert worker (segmentation, perception, retrieval); callers find workers with "
              f"`{_pattern(keys.workers_alive('SERVICE'), service='SERVICE')}` |", ""]
    return lines


# ---------------------------------------------------------------- types in words


def _optional_inner(hint: Any) -> Any | None:
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint):
        return next(a for a in typing.get_args(hint) if a is not type(None))
    return None


def _dims(spec: ArraySpec) -> str:
    return "(" + ", ".join("*" if d is None else str(d) for d in spec.shape) + ("," if len(spec.shape) == 1 else "") + ")"


def wire_type(hint: Any, meta: Any) -> str:
    """What a field looks like on the wire, in words."""
    inner = _optional_inner(hint)
    if inner is not None:
        return f"{wire_type(inner, meta)} or nil"
    if "array" in meta:
        spec = meta["array"]
        wire = np.dtype(spec.dtype).newbyteorder("<").str
        return f"array {spec.dtype} {_dims(spec)}, dtype `\"{wire}\"`".replace("|", "\\|")
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is list:
        return f"list of {wire_type(args[0], {})}"
    if origin is dict:
        return f"map {wire_type(args[0], {})} → {wire_type(args[1], {})}"
    if dataclasses.is_dataclass(hint):
        return _link(hint)
    return {int: "int", float: "float", str: "str", bool: "bool", bytes: "bin"}[hint]


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else repr(value)


def constraints(hint: Any, meta: Any) -> str:
    """What the decoder checks beyond the type, in words."""
    spec = meta.get("array")
    if spec is not None:
        parts = ["finite"] if spec.finite and np.dtype(spec.dtype).kind in "fc" else []
        if spec.check:
            parts.append(codec.ARRAY_CHECKS[spec.check].words)
        return ", ".join(parts)
    bounds: ScalarSpec | None = meta.get("bounds")
    parts = []
    if hint is float:
        parts.append("finite")
    if bounds is not None and bounds.choices:
        parts.append("one of " + ", ".join(f"`{c}`" for c in bounds.choices))
    if bounds is not None and bounds.low is not None and bounds.high is not None:
        parts.append(f"in [{_number(bounds.low)}, {_number(bounds.high)}]")
    elif bounds is not None and bounds.low is not None:
        parts.append(f"≥ {_number(bounds.low)}")
    elif bounds is not None and bounds.high is not None:
        parts.append(f"≤ {_number(bounds.high)}")
    return ", ".join(parts)


# ---------------------------------------------------------------- messages and records


def _fields_table(cls: type) -> list[str]:
    hints = typing.get_type_hints(cls)
    docs = field_docstrings(cls)
    lines = ["| field | type | checked | meaning |", "|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        if f.name == "header":
            continue
        lines.append(f"| `{f.name}` | {wire_type(hints[f.name], f.metadata)} | "
                     f"{constraints(hints[f.name], f.metadata)} | {one_line(docs.get(f.name, ''))} |")
    return lines


def _defined_in(module: types.ModuleType, base: type | None) -> list[type]:
    """Dataclasses defined in ``module``, in source order; messages (``base``) or records (None)."""
    found = [v for v in vars(module).values()
             if inspect.isclass(v) and v.__module__ == module.__name__ and dataclasses.is_dataclass(v)]
    if base is None:
        found = [v for v in found if not issubclass(v, Message)]
    else:
        found = [v for v in found if issubclass(v, base)]
    return sorted(found, key=lambda cls: inspect.getsourcelines(cls)[1])


def _records_used(roots: list[type]) -> set[type]:
    """Every record reachable from the fields of ``roots``."""
    seen: set[type] = set()
    pending = list(roots)
    while pending:
        cls = pending.pop()
        for hint in typing.get_type_hints(cls).values():
            stack = [hint]
            while stack:
                current = stack.pop()
                stack.extend(typing.get_args(current))
                if dataclasses.is_dataclass(current) and current not in seen and current is not codec.Header:
                    seen.add(current)
                    pending.append(current)
    return seen


def _where(cls: type[Message]) -> str:
    topics = [f"`{topic_key(t.topic)}`" for t in TOPIC_TRAFFIC if t.message is cls]
    rpcs = [f"`{rpc_key(m.service, m.name)}` ({'request' if m.request is cls else 'reply'})"
            for m in RPC_METHODS if cls in (m.request, m.reply)]
    if cls is messages.Health:
        topics.append(f"`{_pattern(keys.health('SERVICE', 'INSTANCE'), service='SERVICE', instance='INSTANCE')}`")
    if cls is rpc_messages.RpcError:
        rpcs.append("the error reply of every RPC and of the `fusion/state` query")
    return ", ".join(topics + rpcs) or "—"


def _message_section(cls: type[Message]) -> list[str]:
    doc = one_line(class_docstring(cls))
    return [f"### {cls.__name__}", "", f"Wire `type` `\"{cls.__name__}\"`, `version` {cls.VERSION}. "
            f"{doc}", "", f"On: {_where(cls)}.", "", *_fields_table(cls), ""]


def _record_section(cls: type) -> list[str]:
    doc = one_line(class_docstring(cls))
    return [f"### {cls.__name__}", "", f"A record (a map inside a message; no header). {doc}", "",
            *_fields_table(cls), ""]


def _header_section() -> list[str]:
    docs = field_docstrings(codec.Header)
    rows = {"type": ("str", "The message's class name, e.g. `\"RGBDFrame\"`; selects the schema."),
            "version": ("int", "The schema version of that type, an int (not a bool or a float); a reader "
                               "rejects any other."),
            "robot": ("str", docs["robot"]), "scan": ("str", docs["scan"]),
            "stamp": ("float", docs["stamp"] + f" (finite, in [0, {_number(codec.MAX_STAMP_S)}]; an int is accepted)"),
            "seq": ("int", docs["seq"] + f" (in [0, {_number(codec.MAX_COUNTER)}])")}
    lines = ["## Header", "",
             "Every message is one msgpack map holding these keys next to its own fields "
             "(see [wire-format.md](wire-format.md)):", "", "| key | type | meaning |", "|---|---|---|"]
    lines += [f"| `{name}` | {rows[name][0]} | {one_line(rows[name][1])} |" for name in HEADER_KEYS]
    return lines + [""]


def _limits_section() -> list[str]:
    docs = module_docstrings(codec)
    names = ("MAX_MESSAGE_BYTES", "MAX_ARRAY_DIM", "MAX_ARRAY_ELEMENTS", "MAX_LIST_ITEMS", "MAX_STRING_CHARS",
             "MAX_MESSAGE_ITEMS", "MAX_COUNTER", "MAX_STAMP_S", "WORLD_BOUND_M", "QUATERNION_NORM_TOLERANCE")
    lines = ["## Decoder limits", "", "A payload beyond any of these is rejected (`common/codec.py`):", "",
             "| limit | value | meaning |", "|---|---|---|"]
    values = {name: getattr(codec, name) for name in names}
    lines += [f"| `{name}` | {f'{int(value):,}' if float(value).is_integer() else f'{value:g}'} | "
              f"{one_line(docs.get(name, ''))} |" for name, value in values.items()]
    lines += ["", "Each message type has tighter limits of its own, derived from its schema "
              "(`codec.limits_of`): the largest payload its fields can need, the most map entries and "
              "list items they can hold, and the longest bin (its largest array field). A payload "
              "beyond them is rejected before its values are read.", "",
              "| message | largest payload (bytes) | most entries and items | longest bin (bytes) |",
              "|---|---|---|---|"]
    for cls in sorted(codec.REGISTRY.values(), key=lambda message_type: message_type.__name__):
        limits = codec.limits_of(cls)
        lines.append(f"| {_link(cls)} | {limits.max_bytes:,} | {limits.max_items:,} | {limits.max_bin_len:,} |")
    return lines + [""]


def render() -> str:
    """The whole of docs/messages.md."""
    topic_messages = _defined_in(messages, Message)
    rpc = _defined_in(rpc_messages, Message)
    used = _records_used(topic_messages + rpc)
    records = [cls for module in RECORD_MODULES for cls in _defined_in(module, None) if cls in used]
    grid_values = ", ".join(f"{name} = {getattr(messages, name)}" for name in ("UNKNOWN", "FREE", "OBSTACLE"))
    lines = ["# Messages and key expressions", "",
             "<!-- Generated by `python -m common.message_docs > docs/messages.md` from common/messages.py, "
             "common/rpc_messages.py, common/obb.py, common/keys.py and common/codec.py; "
             "tests/common/test_message_docs.py fails when it drifts. Do not edit by hand. -->", "",
             "Every message of the system, schema v1, with its fields as they travel. How a message is "
             "encoded is in [wire-format.md](wire-format.md); how the messages make a scan is in "
             "[architecture.md](architecture.md). Conventions: metres, seconds and radians; world frame "
             "z up; camera frame OpenCV (x right, y down, z forward); quaternions (w, x, y, z).", "",
             "In the type column, `*` is a dimension of any size, and a letter (`H`, `W`, `K`, `V`) a "
             "dimension that must have the same size wherever it appears in the same record or "
             "message. `checked` lists what the decoder verifies beyond the type. Every field is "
             "present on the wire; only fields typed `… or nil` may be nil.", "",
             *_keys_section(), *_header_section(),
             "## Topic messages", "", "Defined in `common/messages.py`.", "",
             *[line for cls in topic_messages for line in _message_section(cls)],
             "## RPC messages", "", "Defined in `common/rpc_messages.py`.", "",
             *[line for cls in rpc for line in _message_section(cls)],
             "## Records", "",
             f"Nested maps. OccupancyGrid `cells` values: {grid_values}.", "",
             *[line for cls in records for line in _record_section(cls)],
             *_limits_section()]
    return "\n".join(lines).rstrip("\n") + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
