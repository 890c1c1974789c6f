"""Files that are never half written: checkpoints and outputs replaced atomically and durably.

The payload goes to a temporary file in the target's directory, is flushed and fsynced, then
renamed over the target, and the directory is fsynced too; a reader (or a process restarted
after a crash or a power cut) sees the old file or the new one, never part of one.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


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
