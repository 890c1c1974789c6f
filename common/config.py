"""Deployment configuration: one YAML or JSON5 file per deployment, plus environment overrides.

A file looks like::

    robot: robot0
    scan: scan-001
    transport:
      mode: client
      connect: [tcp/127.0.0.1:7447]
      zenoh_config: deploy/zenoh/client.json5   # optional, a real zenoh JSON5 config
    services:
      fusion: {voxel_size_m: 0.01}

Environment overrides, applied after the file: ``RECOMPOSE_ROBOT``, ``RECOMPOSE_SCAN`` (or
``RECOMPOSE_SCAN_FILE``, a file holding the scan id), ``RECOMPOSE_MODE``, ``RECOMPOSE_CONNECT`` / ``RECOMPOSE_LISTEN`` (comma-separated endpoints),
``RECOMPOSE_ZENOH_CONFIG`` (path), and any key path as ``RECOMPOSE__A__B__C=value`` (lower-cased
path, value parsed as YAML), e.g. ``RECOMPOSE__SERVICES__FUSION__VOXEL_SIZE_M=0.02``.

Each service parses its own section into its own dataclass config with :func:`from_dict`,
which rejects unknown keys so a typo fails loudly.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import json5
import yaml

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
"""Where services look for a router when nothing else is configured."""

C = TypeVar("C")

_MIB = 1024 * 1024
RECEIVE_LIMITS = {
    "capture": 64 * _MIB,  # goals, corrections, recompositions (~40 kB seen); a ROS 2 camera's images (4K RGB: 25 MB)
    "fusion": 128 * _MIB,  # frames (640x480: 1.5 MB; 4K colour, depth and mask: 75 MB) and their masks
    "planner": 64 * _MIB,  # fusion states (1.8 MB seen in the simulator's rooms) and the experts' replies
    "segmentation": 128 * _MIB,  # frames to segment, as fusion's
    "perception": 64 * _MIB,  # object point clouds (fusion states' order)
    "retrieval": 64 * _MIB,  # shape queries
    "operator": 4 * _MIB,  # operator states
}
"""Default receive limit per role, bytes: the largest message the role takes in at a 4K camera,
with room to spare. A message over its receiver's limit is dropped by Zenoh on the way in, before
any of it is buffered past the limit; the session lives on. Roles that take in everything (the
recorder, the viewer) and roles not named keep ``transport.max_message_bytes``."""


@dataclass
class TransportConfig:
    """How a process joins the Zenoh network."""

    mode: str = "client"
    """Zenoh mode: client (through a router), peer, or router."""
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    """Endpoints to connect to."""
    listen: list[str] = field(default_factory=list)
    """Endpoints to listen on (routers and peers)."""
    zenoh_config: str | None = None
    """Path of a zenoh JSON5 config file; the fields above override its keys when set."""
    multicast_scouting: bool = False
    """Multicast discovery; off by default (explicit endpoints only)."""
    max_message_bytes: int = 256 * 1024 * 1024 + 64 * 1024
    """Largest Zenoh message this process takes in, bytes (Zenoh's own default is 1 GiB): the
    codec's largest legal message (256 MiB) plus room for Zenoh's framing, so nothing bigger is
    even buffered; a zenoh config file's smaller value is kept. A service takes in at most its
    role's receive limit (``receive_limits``) within it."""
    receive_limits: dict[str, int] = field(default_factory=dict)
    """Per role (``capture``, ``fusion``...), the largest Zenoh message that role's process takes
    in, bytes, in place of RECEIVE_LIMITS' default for it (docs/deployment.md); never more than
    ``max_message_bytes``."""
    shared_memory_bytes: int = 32 * 1024 * 1024
    """Zenoh shared memory this process publishes its large messages (frames, fusion states,
    recompositions) from, bytes; 0 turns shared memory off, sending and receiving. Between
    processes of one machine (Docker: containers sharing ``ipc``) a frame then crosses the router
    as a reference instead of being copied through TCP; elsewhere Zenoh copies it as usual."""


@dataclass
class DeploymentConfig:
    """What every process of one robot's stack shares."""

    robot: str = "robot0"
    """Robot id, the namespace of per-robot topics."""
    scan: str = "scan0"
    """Scan id stamped on every message; a restarted service keeps it."""
    transport: TransportConfig = field(default_factory=TransportConfig)
    """How this process joins the Zenoh network."""
    services: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-service config sections, by service name."""
    health_period_s: float = 2.0
    """Seconds between Health messages."""
    heartbeat_file: str = ""
    """A file the service's loop touches about once a second ("" = none): a container
    healthcheck (``recompose healthcheck``) tells a stuck loop from a live one by its age."""


def from_dict(cls: type[C], data: dict[str, Any] | None, where: str = "") -> C:
    """Build dataclass ``cls`` from a mapping, recursively; unknown keys raise ValueError."""
    data = dict(data or {})
    where = where or cls.__name__
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; known: {sorted(names)}")
    values = {}
    for key, raw in data.items():
        values[key] = _coerce(raw, hints[key], f"{where}.{key}")
    return cls(**values)


def _coerce(raw: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if raw is None:
            return None
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(raw, options[0], where)
    if dataclasses.is_dataclass(hint):
        if not isinstance(raw, dict):
            raise ValueError(f"{where}: expected a mapping, got {raw!r}")
        return from_dict(hint, raw, where)
    if origin in (list, tuple):
        if not isinstance(raw, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {raw!r}")
        args = typing.get_args(hint)
        item = args[0] if args else Any
        items = [_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(raw)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(raw, dict):
            raise ValueError(f"{where}: expected a mapping, got {raw!r}")
        return dict(raw)
    if hint is float and isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return float(raw)
    if hint in (int, str, bool) and not isinstance(raw, hint):
        raise ValueError(f"{where}: expected {hint.__name__}, got {raw!r}")
    if hint is int and isinstance(raw, bool):
        raise ValueError(f"{where}: expected int, got {raw!r}")
    return raw


def to_dict(config: Any) -> Any:
    """Plain dict of a dataclass config (for writing it back to a file)."""
    return dataclasses.asdict(config)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """Parse a YAML (.yaml/.yml) or JSON5 (.json/.json5) config file into a dict."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"cannot read config {path}: {exc}") from exc
    try:
        data = yaml.safe_load(text) if path.suffix in (".yaml", ".yml") else json5.loads(text)
    except Exception as exc:
        raise ValueError(f"config {path} does not parse: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"config {path}: expected a mapping at the top level")
    return data


def _scan_from_file(path: Path) -> str:
    """The scan id written in ``path`` (one line): how the services of one ``docker compose up``
    agree on a fresh scan id that its first step chose."""
    try:
        scan = path.read_text().strip()
    except OSError as exc:
        raise ValueError(f"RECOMPOSE_SCAN_FILE: cannot read {path}: {exc}") from exc
    if not scan or len(scan) > 128 or any(c.isspace() or c in "/*$?#" for c in scan):
        raise ValueError(f"RECOMPOSE_SCAN_FILE: {path} holds no valid scan id: {scan[:40]!r}")
    return scan


def _env_overrides(data: dict[str, Any], env: typing.Mapping[str, str]) -> dict[str, Any]:
    data = {**data, "transport": dict(data.get("transport") or {})}
    simple = {"RECOMPOSE_ROBOT": ("robot",), "RECOMPOSE_SCAN": ("scan",)}
    for name, path in simple.items():
        if name in env:
            data[path[0]] = env[name]
    if "RECOMPOSE_SCAN_FILE" in env and "RECOMPOSE_SCAN" not in env:
        data["scan"] = _scan_from_file(Path(env["RECOMPOSE_SCAN_FILE"]))
    transport = data["transport"]
    if "RECOMPOSE_MODE" in env:
        transport["mode"] = env["RECOMPOSE_MODE"]
    for name in ("CONNECT", "LISTEN"):
        if f"RECOMPOSE_{name}" in env:
            transport[name.lower()] = [e.strip() for e in env[f"RECOMPOSE_{name}"].split(",") if e.strip()]
    if "RECOMPOSE_ZENOH_CONFIG" in env:
        transport["zenoh_config"] = env["RECOMPOSE_ZENOH_CONFIG"]
    for name, value in sorted(env.items()):
        if not name.startswith("RECOMPOSE__"):
            continue
        path = [p.lower() for p in name[len("RECOMPOSE__"):].split("__") if p]
        node = data
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"{name}: {part} is not a mapping")
        node[path[-1]] = yaml.safe_load(value)
    return data


def load_deployment(path: str | Path | None = None,
                    env: typing.Mapping[str, str] | None = None) -> DeploymentConfig:
    """The deployment config from ``path`` (optional) with environment overrides applied."""
    data = read_config_file(path) if path else {}
    data = _env_overrides(data, os.environ if env is None else env)
    return from_dict(DeploymentConfig, data, "config")


def service_config(deployment: DeploymentConfig, service: str, cls: type[C]) -> C:
    """Parse ``deployment.services[service]`` into the service's own config dataclass."""
    return from_dict(cls, deployment.services.get(service, {}), f"services.{service}")
