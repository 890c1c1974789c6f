"""Sharded, seeded, resumable datasets on disk: the manifest and the build loop.

A dataset is a directory::

    DIR/manifest.json        what was asked for and what is done (below)
    DIR/shard-00000.npz      shard 0: arrays of up to ``shard_size`` samples (numpy npz, compressed)
    DIR/shard-00001.npz      ...

``manifest.json``::

    {"format": "recompose-dataset", "version": 1, "kind": "pose" | "scene" | "segmentation",
     "parameters": {"seed", "split", "shard_size", "catalog_hash", "config": {...}},
     "n": N, "n_shards": ceil(N / shard_size), "complete": bool,
     "categories": [...], "symmetries": [...],          # the code tables of index arrays
     "shards": [{"index": k, "file": "shard-0000k.npz", "samples": n_k, "build_s": t_k}, ...]}

Shard k holds samples k * shard_size ... and is a pure function of (parameters, k, its sample
count): its random stream is ``numpy.random.default_rng([seed, kind code, k])``. So a build that
stops can resume — shards listed in the manifest whose file exists are skipped — and two builds
with the same parameters write identical shards. A shard is written to a temporary file and
renamed, then the manifest is rewritten the same way, so a crash never leaves a listed shard
half-written; readers may use the completed shards while a build is still going. Rebuilding into
a directory that holds a dataset of other parameters (or another catalog) is an error; a
different ``n`` is not (the dataset grows or shrinks; a last shard of another size is rebuilt).
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

MANIFEST = "manifest.json"
FORMAT = "recompose-dataset"
FORMAT_VERSION = 1
KIND_CODES = {"pose": 1, "scene": 2, "segmentation": 3}
"""Stream code of each dataset kind, part of every shard's seed."""

ShardMaker = Callable[[int, int, np.random.Generator, Callable[[int], None]], dict[str, np.ndarray]]
"""``make(shard_index, n_samples, rng, advance) -> arrays``; calls ``advance(k)`` as samples are done."""


class DatasetMismatch(ValueError):
    """The directory holds a dataset built with other parameters."""


def shard_file(index: int) -> str:
    return f"shard-{index:05d}.npz"


def shard_rng(seed: int, kind: str, index: int) -> np.random.Generator:
    """The random stream of shard ``index`` of a ``kind`` dataset built with ``seed``."""
    return np.random.default_rng([seed, KIND_CODES[kind], index])


def read_manifest(root: Path | str) -> dict[str, Any]:
    """The manifest of the dataset at ``root`` (FileNotFoundError if there is none)."""
    path = Path(root) / MANIFEST
    manifest = json.loads(path.read_text())
    if manifest.get("format") != FORMAT or manifest.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path}: not a {FORMAT} v{FORMAT_VERSION} manifest")
    return manifest


def completed_shards(root: Path | str) -> list[Path]:
    """Paths of the shards the manifest lists as written, in index order."""
    root = Path(root)
    manifest = read_manifest(root)
    return [root / entry["file"] for entry in sorted(manifest["shards"], key=lambda e: e["index"])
            if entry["index"] < manifest["n_shards"]]


def completed_samples(root: Path | str) -> int:
    """Samples in the completed shards of the dataset at ``root`` (0 when there is none)."""
    try:
        manifest = read_manifest(root)
    except FileNotFoundError:
        return 0
    return sum(entry["samples"] for entry in manifest["shards"] if entry["index"] < manifest["n_shards"])


def load_shard(path: Path | str) -> dict[str, np.ndarray]:
    """Every array of one shard, loaded into memory."""
    with np.load(path, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def iter_shards(root: Path | str) -> Iterator[dict[str, np.ndarray]]:
    """The completed shards of a dataset, one dict of arrays at a time."""
    for path in completed_shards(root):
        yield load_shard(path)


def _write_atomic(path: Path, write: Callable[[Any], None]) -> None:
    partial = path.with_name(f".{path.name}.partial")
    with open(partial, "wb") as handle:
        write(handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)


@contextmanager
def _exclusive(root: Path) -> Iterator[None]:
    """Only one builder per directory at a time (a second one fails at once)."""
    with open(root / ".lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            raise RuntimeError(f"{root}: another build is writing this dataset") from exc
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def build_sharded(root: Path | str, kind: str, n: int, parameters: dict[str, Any], tables: dict[str, list[str]],
                  make_shard: ShardMaker, on_progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Build (or resume) dataset ``kind`` of ``n`` samples into ``root``; returns the manifest.

    ``parameters`` must hold ``seed`` and ``shard_size`` and everything else that decides the
    content (JSON-serialisable); ``tables`` are the code tables index arrays refer to.
    ``on_progress(done, total)`` is called as samples complete (skipped shards count as done).
    """
    if kind not in KIND_CODES:
        raise ValueError(f"kind: expected one of {sorted(KIND_CODES)}, got {kind!r}")
    if n < 1:
        raise ValueError(f"n: expected >= 1, got {n}")
    shard_size = int(parameters["shard_size"])
    if shard_size < 1:
        raise ValueError(f"shard_size: expected >= 1, got {shard_size}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    parameters = json.loads(json.dumps(parameters))
    with _exclusive(root):
        manifest = _resumable_manifest(root, kind, parameters, tables)
        n_shards = math.ceil(n / shard_size)
        manifest.update(n=n, n_shards=n_shards, complete=False)
        done = {e["index"]: e for e in manifest["shards"] if (root / e["file"]).is_file()}
        sizes = [min(shard_size, n - k * shard_size) for k in range(n_shards)]
        finished = sum(size for k, size in enumerate(sizes) if done.get(k, {}).get("samples") == size)
        if on_progress:
            on_progress(finished, n)
        for index, size in enumerate(sizes):
            if done.get(index, {}).get("samples") == size:
                continue

            def advance(count: int, base: int = finished) -> None:
                if on_progress:
                    on_progress(base + count, n)

            started = time.perf_counter()
            arrays = make_shard(index, size, shard_rng(int(parameters["seed"]), kind, index), advance)
            _write_atomic(root / shard_file(index), lambda handle, arrays=arrays: np.savez_compressed(handle, **arrays))
            done[index] = {"index": index, "file": shard_file(index), "samples": size,
                           "build_s": round(time.perf_counter() - started, 3)}
            finished += size
            manifest["shards"] = [done[k] for k in sorted(done)]
            _save_manifest(root, manifest)
        manifest["shards"] = [done[k] for k in sorted(done)]
        manifest["complete"] = True
        _save_manifest(root, manifest)
    return manifest


def _resumable_manifest(root: Path, kind: str, parameters: dict[str, Any],
                        tables: dict[str, list[str]]) -> dict[str, Any]:
    """The existing manifest when it matches ``kind`` and ``parameters``, else a fresh one."""
    fresh = {"format": FORMAT, "version": FORMAT_VERSION, "kind": kind, "parameters": parameters,
             **tables, "n": 0, "n_shards": 0, "complete": False, "shards": []}
    if not (root / MANIFEST).is_file():
        return fresh
    existing = read_manifest(root)
    if existing["kind"] != kind or existing["parameters"] != parameters:
        differing = sorted(key for key in set(parameters) | set(existing["parameters"])
                           if parameters.get(key) != existing["parameters"].get(key))
        raise DatasetMismatch(f"{root} holds a {existing['kind']} dataset with other parameters "
                              f"(differing: {differing or ['kind']}); use another --out")
    return {**existing, **tables}


def _save_manifest(root: Path, manifest: dict[str, Any]) -> None:
    _write_atomic(root / MANIFEST, lambda handle: handle.write(json.dumps(manifest, indent=1).encode()))
