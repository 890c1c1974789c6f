"""A file the recorder can always write to: bytes go to memory and reach the disk when it can.

A full (or failing) disk must not lose a scan's recording: :class:`SpooledFile` takes every
``write`` into memory at once and hands the bytes to the operating system on ``flush``; what the
disk refuses (ENOSPC, EDQUOT, EIO) stays in memory, in order, and the flush raises the OSError so
the caller can say so — the next flush writes it on from where the disk stopped. A file object for
mcap's Writer (``write``, ``tell``, ``flush``, ``close``) and the JSON lines the recorder appends.
"""

from __future__ import annotations

import os
from pathlib import Path


class SpooledFile:
    """A binary file written through an in-memory spool (see the module docstring)."""

    def __init__(self, path: str | os.PathLike, append: bool = False):
        self.path = Path(path)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
        self._fd = os.open(self.path, flags, 0o644)
        self._position = os.lseek(self._fd, 0, os.SEEK_END)
        self._pending = bytearray()
        self.closed = False

    @property
    def pending_bytes(self) -> int:
        """Bytes written and not yet on disk."""
        return len(self._pending)

    def write(self, data: bytes) -> int:
        if self.closed:
            raise ValueError(f"{self.path} is closed")
        self._pending += data
        self._position += len(data)
        return len(data)

    def tell(self) -> int:
        """The logical position: every byte written, on disk or not yet."""
        return self._position

    def flush(self) -> None:
        """Hand the spooled bytes to the disk; OSError (what is left stays spooled) when it refuses them."""
        while self._pending:
            written = os.write(self._fd, self._pending)
            del self._pending[:written]

    def close(self) -> None:
        """Flush and close; OSError, the file still open, when the disk refuses the rest (close again later)."""
        if self.closed:
            return
        self.flush()
        os.fsync(self._fd)
        os.close(self._fd)
        self.closed = True
