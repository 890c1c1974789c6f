"""The RealSense camera's configuration, apart from services.capture.realsense so that a capture
config loads where pyrealsense2 is not installed (its wheels are published for x86-64 only; on
an ARM robot computer, build librealsense with its Python bindings)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RealSenseConfig:
    """The RealSense camera (``capture.camera: realsense``): a live D435i or a recording of one."""

    serial: str = ""
    """Serial number of the device to open; "": the only one connected."""
    width: int = 640
    """Colour and depth width, pixels."""
    height: int = 480
    """Colour and depth height, pixels."""
    fps: int = 30
    """Colour and depth frame rate, frames per second."""
    imu: bool = False
    """Also stream the D435i's accelerometer and gyroscope (:meth:`RealSenseCamera.motion`)."""
    playback: str = ""
    """A RealSense recording (.bag/.db3) to play instead of a live device; "": the live device."""
    real_time: bool = True
    """Play the recording at its recorded pace; False: as fast as frames are taken."""
    timeout_s: float = 5.0
    """Longest wait for a frame, seconds, before it is an error (live) or the recording's end."""
