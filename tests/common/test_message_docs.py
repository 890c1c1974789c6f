"""docs/messages.md is generated from the code and must not drift from it; nor may the hand-kept
traffic table (who publishes and who decodes each key) drift from the services, nor the worked
example of docs/wire-format.md from what the codec writes."""

from __future__ import annotations

import ast
import difflib
import re
from pathlib import Path

import numpy as np
import pytest

from common import codec, keys, messages, rpc_messages
from common.codec import REGISTRY, decode, encode
from common.message_docs import RPC_METHODS, TOPIC_TRAFFIC, render

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "messages.md"


def _fail_with_diff(page: str, expected: str, command: str) -> None:
    diff = "".join(list(difflib.unified_diff(page.splitlines(True), expected.splitlines(True),
                                             "on disk", "from the code"))[:60])
    pytest.fail(f"{PAGE.relative_to(ROOT)} is out of date; regenerate it with {command}\n{diff}")


def test_page_matches_the_code():
    page, expected = PAGE.read_text(), render()
    if page != expected:
        _fail_with_diff(page, expected, "python -m common.message_docs > docs/messages.md")


def test_every_topic_and_message_is_on_the_page():
    assert sorted(t.topic for t in TOPIC_TRAFFIC) == sorted(keys.TOPICS)
    page = render()
    ours = [name for name, cls in REGISTRY.items() if cls.__module__ in (messages.__name__, rpc_messages.__name__)]
    assert len(ours) > 10
    for name in ours:
        assert f"\n### {name}\n" in page, name
    for name in ("OBB", "RobotPose", "Layout", "PlacedObject", "ObjectScan"):
        assert f"\n### {name}\n" in page, name


def test_page_shows_types_shapes_and_bounds():
    page = render()
    assert "| `depth` | array uint16 (H, W), dtype `\"<u2\"` |" in page
    assert "| `instance_mask` | array int32 (H, W), dtype `\"<i4\"` or nil |" in page
    assert "| `state` | str | one of `moving`, `reached`, `failed` |" in page
    assert "| `labels` | list of [InstanceLabel](#instancelabel) |" in page
    assert "`recompose/rpc/perception/<worker>/pose`" in page


# ---------------------------------------------------------------- the traffic table against the services


def _self_calls(path: Path) -> list[tuple[str, list[ast.expr]]]:
    """``self.<method>(args...)`` calls in a module: (method, positional args)."""
    calls = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and isinstance(node.func.value, ast.Name) and node.func.value.id == "self"):
            calls.append((node.func.attr, node.args))
    return calls


def _topic(arg: ast.expr) -> str:
    assert isinstance(arg, ast.Attribute) and isinstance(arg.value, ast.Name) and arg.value.id == "keys", \
        ast.dump(arg)
    return getattr(keys, arg.attr)


def _declared() -> tuple[dict, dict, set]:
    """Per topic the publishing and decoding services; the (service, method, request) RPCs served."""
    publishers: dict[str, set[str]] = {t: set() for t in keys.TOPICS}
    subscribers: dict[str, dict[str, str]] = {t: {} for t in keys.TOPICS}
    served = set()
    for path in sorted((ROOT / "services").glob("*/service.py")):
        service = path.parent.name
        for method, args in _self_calls(path):
            if method in ("publisher", "beat"):
                publishers[_topic(args[0])].add(service)
            elif method in ("subscribe", "subscribe_now"):
                subscribers[_topic(args[0])][service] = args[1].id
            elif method == "serve":
                served.add((service, args[0].value, args[1].id))
    if "RosResults(" in (ROOT / "services" / "capture" / "service.py").read_text():  # its own subscribers
        subscribers[keys.RECOMPOSITION]["capture"] = "Recomposition"
    operator_cli = (ROOT / "services" / "app" / "operator.py").read_text()
    if "keys.OPERATOR_COMMAND" in operator_cli:  # `recompose scan ...`, a client, not a service
        publishers[keys.OPERATOR_COMMAND].add("operator")
    if "keys.OPERATOR_STATE" in operator_cli:
        subscribers[keys.OPERATOR_STATE]["operator"] = "OperatorState"
    for method, args in _self_calls(ROOT / "common" / "runtime.py"):
        if method == "serve" and isinstance(args[0], ast.Constant):
            served.add(("*", args[0].value, args[1].id))
    return publishers, subscribers, served


def test_traffic_table_matches_the_services():
    publishers, subscribers, served = _declared()
    from services.app.monitor import ROUTES

    for traffic in TOPIC_TRAFFIC:
        assert set(traffic.publishers) == publishers[traffic.topic], traffic.topic
        decoded = {service: name for service, name in subscribers[traffic.topic].items()}
        if traffic.topic in ROUTES:
            decoded["monitor"] = ROUTES[traffic.topic].__name__
        assert set(traffic.subscribers) == set(decoded), traffic.topic
        assert set(decoded.values()) <= {traffic.message.__name__}, traffic.topic
    assert {(m.service, m.name, m.request.__name__) for m in RPC_METHODS} == served


def test_rpc_replies_are_the_callers_reply_types():
    """The reply type each caller decodes (planner's Recomposer, fusion's segmentation) is the one the table names."""
    source = "\n".join((ROOT / path).read_text() for path in ("services/planner/recomposer.py",
                                                               "services/fusion/segmentation.py"))
    for method in RPC_METHODS:
        if method.service == "*":
            continue
        assert re.search(rf"\"{method.name}\", [\w\[\]]+, {method.reply.__name__}\b", source), method.name


# ---------------------------------------------------------------- docs/wire-format.md


def _example_goal() -> messages.NavGoal:
    goal = messages.NavGoal(iteration=1, target=messages.RobotPose(x=1.5, y=0.5, yaw=0.0), camera_pitch=0.25,
                            path=np.array([[0.0, 0.0], [1.5, 0.5]]), reason="frontier")
    goal.header.robot, goal.header.scan, goal.header.stamp, goal.header.seq = "robot0", "scan0", 1700000000.25, 3
    return goal


def test_wire_format_example_is_what_the_codec_writes():
    page = (ROOT / "docs" / "wire-format.md").read_text()
    hex_lines = [line for line in page.splitlines() if re.fullmatch(r"[0-9a-f]{32,64}", line)]
    payload = encode(_example_goal())
    assert "".join(hex_lines) == payload.hex()
    assert f"is these {len(payload)} bytes" in page
    assert decode(bytes.fromhex("".join(hex_lines)), messages.NavGoal).path.tolist() == [[0.0, 0.0], [1.5, 0.5]]


def test_wire_format_names_the_limits_page():
    assert "messages.md#decoder-limits" in (ROOT / "docs" / "wire-format.md").read_text()
    assert "## Decoder limits" in render()
    assert f"{codec.MAX_MESSAGE_BYTES:,}" in render()
