"""A recording as the camera: its frames grouped into views as the scan loop takes them.

``recompose scan-file`` plays a recording through the whole pipeline with this camera. The scan
loop fuses one view per goal and a view is a spot the robot stopped at, so the recording's
frames are thinned the same way: a frame starts a new view once the camera has moved
``view_translation_m`` or turned ``view_rotation_deg`` since the last view; the frames between
are dropped (at 30 fps they add little but cost a fusion each). Poses come from the recording
(ScanNet, a session of this project), from a TUM odometry sidecar (recordings.trajectory), or,
for a RealSense recording without one, from its RGB-D frames alone (recordings.tracking: every
frame is tracked, the tracked trajectory written as TUM when ``trajectory_out`` names a file);
frames without a pose are skipped and counted. The camera reads one view ahead, so it knows
when the view it hands out is the recording's last.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.geometry import rotation_angle_deg
from services.capture.recordings import RecordedFrame, RecordingError, open_recording
from services.capture.recordings.tracking import RGBDTracker, TrackingConfig
from services.capture.recordings.trajectory import TUM_HEADER, Trajectory, read_tum, tum_line

log = logging.getLogger(__name__)

POSELESS_FORMATS = (".bag", ".db3")
"""Recordings that carry no camera poses (a RealSense recording): an odometry sidecar gives them,
or tracking."""


def tracks_frames(recording: str | Path, odometry: str) -> bool:
    """Whether a recording's poses are tracked from its frames: a RealSense recording without odometry."""
    return Path(recording).suffix.lower() in POSELESS_FORMATS and not odometry


@dataclass
class FileCameraConfig:
    """A recording played as the camera (``capture.camera: file``)."""

    recording: str = ""
    """The recording: RealSense .bag/.db3, ScanNet .sens, or a session's recording.mcap."""
    odometry: str = ""
    """TUM trajectory of the camera (docs/recordings.md); "": the poses the recording carries, or
    for a RealSense recording, poses tracked from its RGB-D frames."""
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    """RGB-D tracking of a recording without poses."""
    trajectory_out: str = ""
    """Write the tracked camera trajectory here (TUM), when the poses are tracked; "": nowhere."""
    pose_tolerance_s: float = 0.05
    """Largest gap between a frame's timestamp and the odometry pose it takes."""
    view_translation_m: float = 0.3
    """A frame starts a new view once the camera has moved this far since the last view..."""
    view_rotation_deg: float = 20.0
    """... or turned this much."""
    max_poseless_frames: int = 300
    """Give up when this many frames in a row have no pose (a wrong sidecar, or a clock mismatch)."""


class FileCamera:
    """Views of a recording, one per :meth:`frame` call, each with its camera pose."""

    has_poses = True
    """Every frame it hands out carries ``T_world_cam``."""

    def __init__(self, config: FileCameraConfig):
        if not config.recording:
            raise ValueError("capture.file.recording: name the recording to play")
        if config.view_translation_m < 0 or config.view_rotation_deg < 0 or config.pose_tolerance_s < 0:
            raise ValueError("capture.file: view_translation_m, view_rotation_deg and pose_tolerance_s must be >= 0")
        path = Path(config.recording)
        self.config = config
        self.trajectory: Trajectory | None = read_tum(config.odometry) if config.odometry else None
        self.tracker = RGBDTracker(config.tracking) if tracks_frames(path, config.odometry) else None
        """Poses from the frames themselves (a RealSense recording without odometry)."""
        self.recording = open_recording(path)
        self._tracked = None
        if self.tracker is not None and config.trajectory_out:
            Path(config.trajectory_out).parent.mkdir(parents=True, exist_ok=True)
            self._tracked = open(config.trajectory_out, "w")  # noqa: SIM115 (open for the recording's life)
            self._tracked.write(TUM_HEADER + "\n")
        self.frames_read = 0
        self.poseless_frames = 0
        self.views = 0
        self._views = self._select_views()
        try:
            self._ahead: RecordedFrame | None = next(self._views, None)
            if self._ahead is None:
                raise RecordingError(f"{path}: no frame with a camera pose"
                                     + (f" ({self._lost_why()})" if self.tracker is not None else ""))
        except BaseException:
            self.close()  # the recording and the trajectory file are not left open
            raise

    def _posed(self) -> Iterator[RecordedFrame]:
        in_a_row = 0
        for frame in self.recording.frames():
            self.frames_read += 1
            if self.trajectory is not None:
                frame.T_world_cam = self.trajectory.pose_at(frame.timestamp_s, self.config.pose_tolerance_s)
            elif self.tracker is not None:
                frame.T_world_cam = self.tracker.track(frame)
            if frame.T_world_cam is None:
                self.poseless_frames += 1
                in_a_row += 1
                if in_a_row >= self.config.max_poseless_frames:
                    raise RecordingError(f"{self.config.recording}: {in_a_row} frames in a row without a pose (frame "
                                         f"{self.frames_read - 1}, t = {frame.timestamp_s:.3f} s); {self._lost_why()}")
                continue
            in_a_row = 0
            if self._tracked is not None:
                self._tracked.write(tum_line(frame.timestamp_s, frame.T_world_cam) + "\n")
                self._tracked.flush()
            yield frame

    def _lost_why(self) -> str:
        if self.tracker is None:
            return "does the odometry cover the recording's clock?"
        if not self.tracker.started:
            return "tracking needs a view of the floor to start (docs/recordings.md)"
        return "RGB-D tracking lost the camera (moving too fast, or too little depth in view)"

    def _select_views(self) -> Iterator[RecordedFrame]:
        last: np.ndarray | None = None
        for frame in self._posed():
            pose = frame.T_world_cam
            if (last is None or np.linalg.norm(pose[:3, 3] - last[:3, 3]) >= self.config.view_translation_m
                    or rotation_angle_deg(pose, last) >= self.config.view_rotation_deg):
                last = pose
                yield frame

    @property
    def exhausted(self) -> bool:
        """No view is left after those handed out."""
        return self._ahead is None

    def frame(self) -> RecordedFrame:
        """The next view's frame (RecordingError once the recording has none left)."""
        if self._ahead is None:
            raise RecordingError(f"{self.config.recording}: the recording has no more views")
        frame, self._ahead = self._ahead, next(self._views, None)
        self.views += 1
        if self._ahead is None:
            log.info("%s: last view (%d of %d frames read, %d without a pose)%s", self.config.recording,
                     self.views, self.frames_read, self.poseless_frames,
                     f"; tracking {self.tracker.counts}" if self.tracker is not None else "")
        return frame

    def skip(self, views: int) -> None:
        """Drop the first ``views`` views, those a scan took before its capture restarted."""
        while self.views < views and self._ahead is not None:
            self.frame()

    def close(self) -> None:
        self._views.close()
        self.recording.close()
        if self._tracked is not None:
            self._tracked.close()
