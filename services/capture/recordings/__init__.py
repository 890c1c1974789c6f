"""Recorded RGB-D sessions, read frame by frame (docs/recordings.md).

Every format yields the same :class:`RecordedFrame`: colour and depth aligned on one pixel grid,
the intrinsics of that grid, a timestamp, and the camera's pose when the recording carries one.
:func:`open_recording` picks the reader by the file's suffix:

- ``.bag`` / ``.db3``: a RealSense recording (pyrealsense2 playback; no poses),
- ``.sens``: a ScanNet scan (its published layout; a camera-to-world pose per frame),
- ``.mcap``: a session this project recorded (the recorder's ``recording.mcap``; poses included).

A file that cannot be read — cut short, of another format, inconsistent — raises
:class:`RecordingError` with what is wrong, after bounded work; never a hang.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np


class RecordingError(ValueError):
    """A recording that cannot be read: truncated, of a foreign format, or inconsistent."""


@dataclass
class RecordedFrame:
    """One aligned RGB-D frame of a recording."""

    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) uint16 in ``depth_scale`` units on the colour pixel grid, 0 = invalid."""
    depth_scale: float
    """Metres per depth unit."""
    K: np.ndarray
    """(3, 3) pinhole intrinsics of that pixel grid."""
    timestamp_s: float
    """Capture time, seconds (the recording's clock)."""
    T_world_cam: np.ndarray | None = None
    """(4, 4) camera-to-world pose, OpenCV axes (x right, y down, z forward), world z up; None when
    the recording has no pose for this frame."""


class Recording(Protocol):
    """An open recording."""

    def frames(self) -> Iterator[RecordedFrame]:
        """The frames in recording order (once)."""

    def close(self) -> None:
        """Release the file."""


SUFFIXES = (".bag", ".db3", ".sens", ".mcap")
"""The recording formats :func:`open_recording` reads."""


def open_recording(path: Path | str) -> Recording:
    """Open ``path`` with the reader of its format (RecordingError for anything else)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix in (".bag", ".db3"):
        from services.capture.realsense import RealSensePlayback

        return RealSensePlayback(path, real_time=False)
    if suffix == ".sens":
        from services.capture.recordings.scannet import SensRecording

        return SensRecording(path)
    if suffix == ".mcap":
        from services.capture.recordings.session import SessionRecording

        return SessionRecording(path)
    raise RecordingError(f"{path}: unknown recording format {suffix!r}; expected one of {', '.join(SUFFIXES)}")
