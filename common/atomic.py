"""Files that are never half written: checkpoints and outputs replaced atomically and durably.

The payload goes to a temporary file in the target's directory, is flushed and fsynced, then
renamed over the target, and the directory is fsynced too; a reader (or a process restarted
after a crash or a power cut) sees the old file or the new one, never part of one.

A checkpoint also keeps its previous generation (:func:`write_generation`: ``<name>.prev``), so
one whose current file is unreadable (corrupted on disk, edited, cut short by a failing disk)
falls back to the state before (:func:`read_generations`) instead of starting empty.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


def write_atomic(path: str | os.PathLike, payload: bytes, mode: int = 0o644) -> None:
    """Replace ``path`` with ``payload`` atomically (temporary file, fsync, rename, directory fsync);
    the file gets ``mode`` (temporary files are private until then)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(temporary, mode)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def previous_generation(path: str | os.PathLike) -> Path:
    """Where :func:`write_generation` keeps the generation before ``path``'s current one."""
    path = Path(path)
    return path.with_name(path.name + ".prev")


def write_generation(path: str | os.PathLike, payload: bytes, mode: int = 0o644) -> None:
    """Replace ``path`` with ``payload`` as :func:`write_atomic` does, keeping its current content
    as the previous generation first (a hard link renamed over ``<name>.prev``: atomic too, and no copy)."""
    path = Path(path)
    if path.exists():
        link = path.with_name(f".{path.name}.prev.tmp")
        link.unlink(missing_ok=True)
        os.link(path, link)
        os.replace(link, previous_generation(path))
    write_atomic(path, payload, mode)


def read_generations(path: str | os.PathLike, parse: Callable[[bytes], T]) -> tuple[T | None, list[str]]:
    """``parse`` of ``path``'s current generation, or of its previous one when the current is
    missing or ``parse`` raises ValueError/KeyError/TypeError on it; None when neither is usable.
    Also returns why each unusable generation was passed over (for the caller's warning)."""
    problems = []
    for candidate in (Path(path), previous_generation(path)):
        try:
            payload = candidate.read_bytes()
        except FileNotFoundError:
            continue
        try:
            return parse(payload), problems
        except (ValueError, KeyError, TypeError) as exc:
            problems.append(f"{candidate.name}: {type(exc).__name__}: {exc}")
    return None, problems
