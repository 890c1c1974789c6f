"""Fusion checkpoints: the memory survives a crash (docs/architecture.md).

After every view the whole fusion state (objects, grid layers, the last published SceneState)
is written to ``<root>/<robot>/<scan>/fusion.ckpt``; a fusion that starts for the same robot and
scan restores it, so one killed with SIGKILL mid-scan comes back as it was after the last view.
Writes are atomic: the payload goes to a temporary file in the same directory, is flushed to
disk, then renamed over the checkpoint, so a reader sees the old file or the new one, never half.
It is written twice, the second time as ``fusion.ckpt.mirror``: a checkpoint that cannot be read
(corrupted on disk) is passed over for its mirror copy, with the reason, so a restart loses nothing.

The file is msgpack: a map with ``format``, ``robot``, ``scan`` and the state tree, numpy arrays
as ``{"__ndarray__": dtype, "shape", "data"}`` maps (little-endian, C order).
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from common.atomic import read_mirrored, write_mirrored
from common.paths import state_dir

FORMAT = 1
"""Layout version of checkpoint files; other versions are ignored on restore."""


def checkpoint_root(directory: str = "") -> Path:
    """The directory per-robot checkpoints live under: ``directory`` when given, else
    ``$RECOMPOSE_CACHE/state``, else ``~/.cache/recompose/state`` (the root capture uses too)."""
    return state_dir(directory)


def _file_name(name: str) -> str:
    """``name`` if it is a safe file name, else a sanitised form with a short hash (still unique)."""
    if re.fullmatch(r"[A-Za-z0-9_.-]+", name) and not name.startswith("."):
        return name
    digest = hashlib.sha1(name.encode()).hexdigest()[:10]
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)[:40] + "-" + digest


def checkpoint_path(directory: str, robot: str, scan: str) -> Path:
    """``<root>/<robot>/<scan>/fusion.ckpt`` (see :func:`checkpoint_root`)."""
    return checkpoint_root(directory) / _file_name(robot) / _file_name(scan) / "fusion.ckpt"


def _encode(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        return {"__ndarray__": array.dtype.newbyteorder("<").str, "shape": list(array.shape),
                "data": array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()}
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot checkpoint {type(value).__name__}")


def _decode(value: dict[str, Any]) -> Any:
    if "__ndarray__" in value:
        return np.frombuffer(value["data"], dtype=np.dtype(value["__ndarray__"])).reshape(value["shape"]).copy()
    return value


def pack_state(robot: str, scan: str, state: dict[str, Any]) -> bytes:
    """The checkpoint payload of ``state`` (a tree of dicts, lists, scalars, bytes, arrays)."""
    return msgpack.packb({"format": FORMAT, "robot": robot, "scan": scan, "state": state},
                         default=_encode, use_bin_type=True)


def unpack_state(payload: bytes, robot: str, scan: str) -> dict[str, Any]:
    """The state tree of a checkpoint payload; ValueError if it is not one of this robot and scan."""
    try:
        content = msgpack.unpackb(payload, object_hook=_decode, raw=False, strict_map_key=False)
    except Exception as exc:
        raise ValueError(f"checkpoint does not parse: {exc}") from exc
    if not isinstance(content, dict) or content.get("format") != FORMAT:
        raise ValueError(f"checkpoint format {content.get('format') if isinstance(content, dict) else '?'}, "
                         f"expected {FORMAT}")
    if (content.get("robot"), content.get("scan")) != (robot, scan):
        raise ValueError(f"checkpoint of robot {content.get('robot')!r} scan {content.get('scan')!r}, "
                         f"expected {robot!r} {scan!r}")
    return content["state"]


def save_checkpoint(path: Path, robot: str, scan: str, state: dict[str, Any]) -> int:
    """Write the checkpoint and its mirror copy; returns its size in bytes. OSError when it cannot
    be written (a full disk): what was there stays."""
    payload = pack_state(robot, scan, state)
    write_mirrored(path, payload)
    return len(payload)


def load_checkpoint(path: Path, robot: str, scan: str) -> tuple[dict[str, Any] | None, list[str]]:
    """The state stored at ``path`` — or, when that file is unusable, in its mirror copy — and why
    each file passed over was unusable; None when there is no usable one."""
    return read_mirrored(path, lambda payload: unpack_state(payload, robot, scan))
