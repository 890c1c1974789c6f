"""Files that are never half written: checkpoints and outputs replaced atomically and durably.

The payload goes to a temporary file in the target's directory, is flushed and fsynced, then
renamed over the target, and the directory is fsynced too; a reader (or a process restarted
after a crash or a power cut) sees the old file or the new one, never part of one.

A checkpoint is also kept twice (:func:`write_mirrored`: ``<name>.mirror``, written after the file
itself), so one whose file is unreadable (corrupted on disk, edited, cut short by a failing disk)
is restored from its mirror copy (:func:`read_mirrored`) instead of starting empty: the same state,
or — killed between the two writes, when the file itself is sound — the one before.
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


def mirror_path(path: str | os.PathLike) -> Path:
    """Where :func:`write_mirrored` keeps the mirror copy of ``path``."""
    path = Path(path)
    return path.with_name(path.name + ".mirror")


def write_mirrored(path: str | os.PathLike, payload: bytes, mode: int = 0o644) -> None:
    """Write ``payload`` to ``path`` and then to its mirror copy, each as :func:`write_atomic` does:
    at every moment one of the two holds a whole, current-or-previous state."""
    write_atomic(path, payload, mode)
    write_atomic(mirror_path(path), payload, mode)


def read_mirrored(path: str | os.PathLike, parse: Callable[[bytes], T]) -> tuple[T | None, list[str]]:
    """``parse`` of ``path``, or of its mirror copy when ``path`` is missing or ``parse`` raises
    ValueError/KeyError/TypeError/UnicodeError on it; None when neither is usable. Also returns why
    each unusable file was passed over (for the caller's warning)."""
    problems = []
    for candidate in (Path(path), mirror_path(path)):
        try:
            payload = candidate.read_bytes()
        except FileNotFoundError:
            continue
        try:
            return parse(payload), problems
        except (ValueError, KeyError, TypeError) as exc:
            problems.append(f"{candidate.name}: {type(exc).__name__}: {exc}")
    return None, problems
