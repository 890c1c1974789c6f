"""A session this project recorded: the RGB-D frames of a recorder's ``recording.mcap``.

The recorder keeps every message of a scan as it travelled (services/recorder/recording.py); the
frames (``sensor/rgbd``) carry their camera pose by the base's odometry (``T_odom_cam``), which
a replay takes as the recording's pose (and localises afresh), so it needs no sidecar.
Instance masks a simulated oracle scan recorded are dropped: a replay segments its frames afresh.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from common import keys
from common.codec import MessageError, decode
from common.messages import RGBDFrame
from services.capture.recordings import RecordedFrame, RecordingError
from services.recorder.recording import recorded_messages


class SessionRecording:
    """The frames of an MCAP recording, in recording order."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        with open(self.path, "rb") as stream:
            magic = stream.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise RecordingError(f"{self.path}: not an MCAP file (it does not start with MCAP's magic bytes)")

    def frames(self) -> Iterator[RecordedFrame]:
        count = 0
        try:
            for message in recorded_messages(self.path):
                if not message.topic.endswith("/" + keys.RGBD):
                    continue
                try:
                    frame = decode(message.payload, RGBDFrame)
                except MessageError as exc:
                    raise RecordingError(f"{self.path}: frame {count} does not decode: {exc}") from exc
                count += 1
                yield RecordedFrame(color=frame.color, depth=frame.depth, depth_scale=frame.depth_scale, K=frame.K,
                                    timestamp_s=frame.header.stamp, T_world_cam=frame.T_odom_cam)
        except RecordingError:
            raise
        except Exception as exc:  # the mcap reader and its decompressors raise many types on a damaged file
            raise RecordingError(f"{self.path}: unreadable after {count} frames: {type(exc).__name__}: {exc}") from exc
        if count == 0:
            raise RecordingError(f"{self.path}: holds no {keys.RGBD} frames")

    def close(self) -> None:
        """Nothing stays open between frames."""
