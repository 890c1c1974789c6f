"""The odometry sidecar of a recording: camera poses in the TUM RGB-D trajectory format.

One pose per line, ``timestamp tx ty tz qx qy qz qw``: seconds on the recording's clock, the
camera's optical centre in the world (metres, z up) and its orientation as a unit quaternion
(OpenCV camera axes: x right, y down, z forward); ``#`` starts a comment. The format of the TUM
RGB-D benchmark, which most SLAM and odometry tools write. A wheel-odometry base gives the
camera's pose as ``T_world_base @ T_base_cam`` (the mount calibration, docs/recordings.md).
A frame takes the pose nearest its timestamp, if one lies within the tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.geometry import make_pose, matrix_to_quat, quat_to_matrix
from services.capture.recordings import RecordingError

MAX_POSES = 10_000_000
"""Longest trajectory read (about 28 hours at 100 Hz)."""
MAX_BYTES = 1 << 30
"""Largest sidecar file read."""


@dataclass
class Trajectory:
    """Timestamped camera poses, sorted by time."""

    times_s: np.ndarray
    """(N,) seconds, increasing."""
    poses: np.ndarray
    """(N, 4, 4) ``T_world_cam``."""

    def pose_at(self, timestamp_s: float, tolerance_s: float) -> np.ndarray | None:
        """The pose nearest ``timestamp_s``, or None when none lies within ``tolerance_s``."""
        if not len(self.times_s):
            return None
        index = int(np.searchsorted(self.times_s, timestamp_s))
        near = [i for i in (index - 1, index) if 0 <= i < len(self.times_s)]
        best = min(near, key=lambda i: abs(self.times_s[i] - timestamp_s))
        return self.poses[best].copy() if abs(self.times_s[best] - timestamp_s) <= tolerance_s else None


def read_tum(path: Path | str) -> Trajectory:
    """Read a TUM trajectory (RecordingError naming the line for anything malformed)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such odometry file")
    if path.stat().st_size > MAX_BYTES:
        raise RecordingError(f"{path}: {path.stat().st_size} bytes; an odometry file is at most {MAX_BYTES}")
    times, poses = [], []
    with open(path, encoding="utf-8", errors="replace") as stream:
        for number, line in enumerate(stream, start=1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            if len(times) >= MAX_POSES:
                raise RecordingError(f"{path}: more than {MAX_POSES} poses")
            try:
                values = np.array([float(v) for v in text.replace(",", " ").split()])
            except ValueError:
                raise RecordingError(f"{path}:{number}: expected 8 numbers (t tx ty tz qx qy qz qw), "
                                     f"got {text[:80]!r}") from None
            if values.shape != (8,) or not np.isfinite(values).all():
                raise RecordingError(f"{path}:{number}: expected 8 finite numbers (t tx ty tz qx qy qz qw), "
                                     f"got {text[:80]!r}")
            norm = np.linalg.norm(values[4:])
            if abs(norm - 1.0) > 1e-2:
                raise RecordingError(f"{path}:{number}: the quaternion's norm is {norm:.4f}, not 1")
            times.append(values[0])
            wxyz = values[[7, 4, 5, 6]] / norm  # TUM writes qx qy qz qw; common.geometry takes w first
            poses.append(make_pose(quat_to_matrix(wxyz), values[1:4]))
    if not times:
        raise RecordingError(f"{path}: no poses")
    times_s = np.array(times)
    order = np.argsort(times_s, kind="stable")
    return Trajectory(times_s=times_s[order], poses=np.array(poses)[order])


TUM_HEADER = "# timestamp tx ty tz qx qy qz qw  (T_world_cam, OpenCV camera axes, world z up)"


def tum_line(time_s: float, pose: np.ndarray) -> str:
    """One TUM line of ``pose`` (4, 4) at ``time_s``."""
    pose = np.asarray(pose, dtype=np.float64)
    w, x, y, z = matrix_to_quat(pose[:3, :3])
    return " ".join(f"{v:.9f}" for v in (float(time_s), *pose[:3, 3], x, y, z, w))


def write_tum(path: Path | str, times_s: np.ndarray, poses: np.ndarray) -> None:
    """Write ``poses`` (N, 4, 4) at ``times_s`` (N,) as a TUM trajectory."""
    lines = [TUM_HEADER, *(tum_line(t, pose) for t, pose in zip(np.asarray(times_s, dtype=np.float64), poses,
                                                               strict=True))]
    Path(path).write_text("\n".join(lines) + "\n")
