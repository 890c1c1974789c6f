"""The Intel RealSense D435i through pyrealsense2: the live camera, its recordings, and a writer.

- :class:`RealSenseCamera` is the capture service's ``realsense`` camera (docs/recordings.md): a
  live device through ``rs.pipeline`` (colour RGB8 + depth Z16, depth aligned to colour with
  ``rs.align``, intrinsics and depth scale read from the device, accel + gyro optional), or a
  recording played as if live.
- :class:`RealSensePlayback` reads a RealSense recording (rosbag2 ``.db3``, rosbag1 ``.bag``) as
  the ``Recording`` of services.capture.recordings. It drives the playback device's sensors itself
  rather than through ``rs.pipeline``: a pipeline on a file drops the first frames (the file
  starts playing before the pipeline listens) and hands out framesets pairing a new colour frame
  with the previous depth frame. Here the playback is paused while its sensors start, so it
  replays from the first frame, and colour and depth are paired by timestamp.
- :func:`write_realsense_recording` writes frames as a real RealSense recording, through
  pyrealsense2's software device and recorder: what the simulator's scans and the tests play back.
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyrealsense2 as rs

from services.capture.realsense_config import RealSenseConfig
from services.capture.recordings import RecordedFrame, RecordingError


class RealSenseError(RuntimeError):
    """The RealSense camera cannot be opened, or stopped delivering frames."""


COLOR_CHANNELS = {rs.format.rgb8: [0, 1, 2], rs.format.bgr8: [2, 1, 0], rs.format.rgba8: [0, 1, 2],
                  rs.format.bgra8: [2, 1, 0]}
"""Colour formats read, with the channels that make them RGB."""


def intrinsics_matrix(intrinsics: rs.intrinsics) -> np.ndarray:
    """(3, 3) float64 pinhole K of a stream's ``rs.intrinsics`` (its distortion is not modelled)."""
    return np.array([[intrinsics.fx, 0.0, intrinsics.ppx], [0.0, intrinsics.fy, intrinsics.ppy], [0.0, 0.0, 1.0]])


def on_color_grid(depth: rs.video_stream_profile, color: rs.video_stream_profile) -> bool:
    """Whether depth pixels already are colour pixels: same intrinsics, identity extrinsics."""
    a, b = depth.get_intrinsics(), color.get_intrinsics()
    extrinsics = depth.get_extrinsics_to(color)
    return ((a.width, a.height) == (b.width, b.height)
            and np.allclose([a.fx, a.fy, a.ppx, a.ppy, *a.coeffs], [b.fx, b.fy, b.ppx, b.ppy, *b.coeffs])
            and np.allclose(np.reshape(extrinsics.rotation, (3, 3)), np.eye(3), atol=1e-6)
            and np.allclose(extrinsics.translation, 0.0, atol=1e-6))


def depth_units(scale: float) -> float:
    """Metres per depth unit from a device's float32 option, as the decimal it was set to (the
    shortest that reads back as that float32: 0.001, not 0.0010000000474974513)."""
    return float(str(np.float32(scale)))


def recorded_frame(color: rs.video_frame, depth: rs.depth_frame, depth_scale: float, K: np.ndarray) -> RecordedFrame:
    """A colour frame and the depth frame on its grid as a :class:`RecordedFrame` (arrays copied)."""
    channels = COLOR_CHANNELS[color.get_profile().format()]
    pixels = np.asanyarray(color.get_data())
    return RecordedFrame(color=np.ascontiguousarray(pixels[..., channels]), depth=np.asanyarray(depth.get_data()).copy(),
                         depth_scale=depth_scale, K=K.copy(), timestamp_s=color.get_timestamp() / 1000.0)


def connected_devices() -> dict[str, str]:
    """Serial number -> name of every RealSense device connected now."""
    return {device.get_info(rs.camera_info.serial_number): device.get_info(rs.camera_info.name)
            for device in rs.context().query_devices()}


def pick_serial(serial: str) -> str:
    """The serial of the device to open: ``serial`` if connected, or the only device when ""."""
    devices = connected_devices()
    listing = ", ".join(f"{name} {number}" for number, name in devices.items()) or "none"
    if serial and serial not in devices:
        raise RealSenseError(f"no RealSense device with serial {serial!r} is connected (connected: {listing})")
    if not serial and len(devices) != 1:
        raise RealSenseError("no RealSense device is connected" if not devices else
                             f"several RealSense devices are connected ({listing}); set realsense.serial")
    return serial or next(iter(devices))


@dataclass
class MotionSample:
    """The D435i's latest IMU readings, camera axes."""

    accel_mps2: np.ndarray | None
    """(3,) acceleration, m/s^2 (gravity included); None before the first sample."""
    gyro_radps: np.ndarray | None
    """(3,) angular velocity, rad/s; None before the first sample."""


class _LiveDevice:
    """A connected D435i streaming through ``rs.pipeline``, depth aligned to colour."""

    def __init__(self, config: RealSenseConfig):
        self.serial = pick_serial(config.serial)
        self.timeout_ms = int(config.timeout_s * 1000)
        streams = rs.config()
        streams.enable_device(self.serial)
        streams.enable_stream(rs.stream.color, config.width, config.height, rs.format.rgb8, config.fps)
        streams.enable_stream(rs.stream.depth, config.width, config.height, rs.format.z16, config.fps)
        self.pipeline = rs.pipeline()
        try:
            profile = self.pipeline.start(streams)
        except RuntimeError as error:
            raise RealSenseError(f"RealSense {self.serial}: cannot stream colour + depth {config.width}x"
                                 f"{config.height} at {config.fps} fps: {error}") from None
        try:
            self.depth_scale = depth_units(profile.get_device().first_depth_sensor().get_depth_scale())
            self.K = intrinsics_matrix(profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics())
        except RuntimeError as error:
            self.pipeline.stop()
            raise RealSenseError(f"RealSense {self.serial}: cannot read its depth units or intrinsics: {error}") from None
        self.align = rs.align(rs.stream.color)
        self.motion = MotionSample(None, None)
        self.motion_pipeline = self._start_imu() if config.imu else None

    def _start_imu(self) -> rs.pipeline:
        """A second pipeline on the motion module, keeping the latest accel and gyro readings."""
        streams = rs.config()
        streams.enable_device(self.serial)
        streams.enable_stream(rs.stream.accel)
        streams.enable_stream(rs.stream.gyro)

        def on_motion(frame: rs.frame) -> None:
            data = frame.as_motion_frame().get_motion_data()
            reading = np.array([data.x, data.y, data.z])
            if frame.get_profile().stream_type() == rs.stream.accel:
                self.motion = MotionSample(reading, self.motion.gyro_radps)
            else:
                self.motion = MotionSample(self.motion.accel_mps2, reading)

        pipeline = rs.pipeline()
        try:
            pipeline.start(streams, on_motion)
        except RuntimeError as error:
            self.pipeline.stop()
            raise RealSenseError(f"RealSense {self.serial}: cannot stream its IMU: {error}") from None
        return pipeline

    def frame(self) -> RecordedFrame:
        ok, frames = self.pipeline.try_wait_for_frames(self.timeout_ms)
        if not ok:
            raise RealSenseError(f"RealSense {self.serial}: no frame within {self.timeout_ms / 1000:g} s")
        aligned = self.align.process(frames)
        return recorded_frame(aligned.get_color_frame(), aligned.get_depth_frame(), self.depth_scale, self.K)

    def close(self) -> None:
        for pipeline in (self.pipeline, self.motion_pipeline):
            if pipeline is not None:
                pipeline.stop()


class RealSenseCamera:
    """The capture service's RealSense camera (the rig's ``Camera``): a live D435i, or the recording
    ``config.playback`` played as if live. Its frames carry no pose; the base and mount give it."""

    has_poses = False
    """A RealSense frame carries no ``T_world_cam``."""

    def __init__(self, config: RealSenseConfig):
        if config.timeout_s <= 0:
            raise ValueError(f"realsense.timeout_s: expected > 0, got {config.timeout_s}")
        self.config = config
        self.device = None if config.playback else _LiveDevice(config)
        self.recording = (RealSensePlayback(config.playback, config.real_time, config.timeout_s)
                          if config.playback else None)
        self._frames = self.recording.frames() if self.recording else None
        self._ahead = next(self._frames, None) if self._frames else None
        if self.recording and self._ahead is None:
            self.recording.close()
            raise RecordingError(f"{config.playback}: the recording has no colour + depth frame")

    @property
    def exhausted(self) -> bool:
        """The recording played has no frame left; a live camera never is."""
        return self.recording is not None and self._ahead is None

    def frame(self) -> RecordedFrame:
        """The next frame: colour, depth aligned to it, K and depth scale (RealSenseError on a
        timeout, RecordingError past a recording's end)."""
        if self.device is not None:
            return self.device.frame()
        if self._ahead is None:
            raise RecordingError(f"{self.config.playback}: the recording has no more frames")
        frame, self._ahead = self._ahead, next(self._frames, None)
        return frame

    def motion(self) -> MotionSample:
        """The latest accelerometer and gyroscope readings (needs ``imu``; a live device only)."""
        if self.device is None or self.device.motion_pipeline is None:
            raise RealSenseError("the IMU is off: set realsense.imu on a live device")
        return self.device.motion

    def skip(self, views: int) -> None:
        """Resume after a restart: a recording drops its first ``views`` frames, a live camera nothing."""
        for _ in range(views if self.recording else 0):
            if self._ahead is None:
                return
            self.frame()

    def close(self) -> None:
        """Stop streaming and release the device or file."""
        if self.device is not None:
            self.device.close()
        if self.recording is not None:
            self.recording.close()


class RealSensePlayback:
    """A RealSense recording (``.db3`` rosbag2 or ``.bag`` rosbag1) read frame by frame: colour,
    depth on the colour grid (aligned with ``rs.align`` unless recorded on it), K of the colour
    stream and the recorded depth units. No poses."""

    def __init__(self, path: Path | str, real_time: bool = False, timeout_s: float = 5.0):
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such file")
        self.timeout_s = timeout_s
        try:
            self.device = rs.context().load_device(str(self.path))
            self.playback = self.device.as_playback()
            self.playback.set_real_time(real_time)
            self.color_profile, color_sensor = self._stream(rs.stream.color, tuple(COLOR_CHANNELS))
            self.depth_profile, depth_sensor = self._stream(rs.stream.depth, (rs.format.z16,))
            if not depth_sensor.is_depth_sensor():
                raise RecordingError(f"{self.path}: its depth stream records no depth units")
            self.depth_scale = depth_units(depth_sensor.as_depth_sensor().get_depth_scale())
            self.K = intrinsics_matrix(self.color_profile.get_intrinsics())
            self.align = None if on_color_grid(self.depth_profile, self.color_profile) else rs.align(rs.stream.color)
        except RuntimeError as error:
            raise RecordingError(f"{self.path}: not a readable RealSense recording ({error})") from None
        self.period_ms = 1000.0 / max(self.color_profile.fps(), 1)
        self.sensors: dict[int, tuple[rs.sensor, list[rs.stream_profile]]] = {}
        for sensor, profile in ((color_sensor, self.color_profile), (depth_sensor, self.depth_profile)):
            self.sensors.setdefault(id(sensor), (sensor, []))[1].append(profile)
        self.started = False
        self.closed = threading.Event()
        self.arrived: queue.Queue = queue.Queue(maxsize=8)

    def _stream(self, stream: rs.stream, formats: tuple) -> tuple[rs.video_stream_profile, rs.sensor]:
        """The recorded profile of ``stream`` in one of ``formats``, and its sensor."""
        for sensor in self.device.query_sensors():
            for profile in sensor.get_stream_profiles():
                if profile.stream_type() == stream and profile.format() in formats:
                    return profile.as_video_stream_profile(), sensor
        raise RecordingError(f"{self.path}: no {stream.name} stream in "
                             f"{' or '.join(f.name.upper() for f in formats)}")

    def _on_frame(self, frame: rs.frame) -> None:
        """Playback thread: hand the frame over (waiting while the consumer is behind, unless closed)."""
        frame.keep()
        while not self.closed.is_set():
            try:
                self.arrived.put(frame, timeout=0.1)
                return
            except queue.Full:
                pass

    def _start(self) -> None:
        """Start the sensors with the playback paused (a started sensor would get frames before the
        others listen); resuming replays the file from its first frame."""
        self.started = True
        self.playback.pause()
        for sensor, profiles in self.sensors.values():
            sensor.open(profiles)
        for sensor, _ in self.sensors.values():
            sensor.start(self._on_frame)
        self.playback.resume()

    def _next(self) -> rs.frame | None:
        """The next frame played, None at the end of the file (the playback stopped)."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                return self.arrived.get(timeout=0.02)
            except queue.Empty:
                if self.playback.current_status() == rs.playback_status.stopped:
                    try:
                        return self.arrived.get_nowait()
                    except queue.Empty:
                        return None
                if time.monotonic() > deadline:
                    raise RecordingError(f"{self.path}: no frame played for {self.timeout_s:g} s") from None

    def _pairs(self) -> Iterator[tuple[rs.frame, rs.frame]]:
        """Colour and depth frames paired by timestamp (within half a colour frame period); a frame
        without a partner is dropped."""
        color_id, depth_id = self.color_profile.unique_id(), self.depth_profile.unique_id()
        colors, depths = deque(maxlen=4), deque(maxlen=4)
        while (frame := self._next()) is not None:
            stream_id = frame.get_profile().unique_id()
            if stream_id in (color_id, depth_id):
                (colors if stream_id == color_id else depths).append(frame)
            while colors and depths:
                offset_ms = colors[0].get_timestamp() - depths[0].get_timestamp()
                if abs(offset_ms) <= self.period_ms / 2:
                    yield colors.popleft(), depths.popleft()
                else:
                    (depths if offset_ms > 0 else colors).popleft()

    def _on_color_grid(self, color: rs.frame, depth: rs.frame) -> rs.depth_frame:
        """``depth`` aligned to ``color``'s pixel grid through a frameset and ``rs.align``."""
        pair = rs.frame_queue(1)
        block = rs.processing_block(lambda first, source: source.frame_ready(
            source.allocate_composite_frame([first, depth])))
        block.start(pair)
        block.invoke(color)
        return self.align.process(pair.wait_for_frame(int(self.timeout_s * 1000)).as_frameset()).get_depth_frame()

    def frames(self) -> Iterator[RecordedFrame]:
        """The frames in recording order (once)."""
        if self.started:
            raise RecordingError(f"{self.path}: frames() reads the recording once")
        if self.closed.is_set():
            raise RecordingError(f"{self.path}: the recording is closed")
        try:
            try:
                self._start()
            except RuntimeError as error:
                raise RecordingError(f"{self.path}: cannot play the recording ({error})") from None
            for color, depth in self._pairs():
                if self.align is not None:
                    depth = self._on_color_grid(color, depth)
                yield recorded_frame(color, depth.as_depth_frame(), self.depth_scale, self.K)
        finally:
            self.close()

    def close(self) -> None:
        """Stop the playback and release the file (idempotent)."""
        if self.closed.is_set():
            return
        self.closed.set()
        if self.started:
            for sensor, _ in self.sensors.values():
                sensor.stop()
            for sensor, _ in self.sensors.values():
                sensor.close()
        while not self.arrived.empty():
            self.arrived.get_nowait()
        self.sensors.clear()
        self.device = self.playback = None

    def __enter__(self) -> RealSensePlayback:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _video_stream(stream: rs.stream, uid: int, fmt: rs.format, bpp: int, intrinsics: rs.intrinsics,
                  fps: int) -> rs.video_stream:
    """A software sensor's stream description."""
    description = rs.video_stream()
    description.type, description.index, description.uid = stream, 0, uid
    description.width, description.height, description.fps = intrinsics.width, intrinsics.height, fps
    description.fmt, description.bpp, description.intrinsics = fmt, bpp, intrinsics
    return description


def _check_frame(frame, index: int, first) -> None:
    """ValueError unless ``frame`` has the first frame's size, K and depth scale, with the right dtypes."""
    height, width = first.depth.shape
    if frame.color.shape != (height, width, 3) or frame.color.dtype != np.uint8:
        raise ValueError(f"frame {index}: colour expected ({height}, {width}, 3) uint8, got "
                         f"{frame.color.shape} {frame.color.dtype}")
    if frame.depth.shape != (height, width) or frame.depth.dtype != np.uint16:
        raise ValueError(f"frame {index}: depth expected ({height}, {width}) uint16, got "
                         f"{frame.depth.shape} {frame.depth.dtype}")
    if not np.allclose(frame.K, first.K) or frame.depth_scale != first.depth_scale:
        raise ValueError(f"frame {index}: K and depth_scale must be those of frame 0 (one stream per recording)")


def write_realsense_recording(path: Path | str, frames: Iterable, fps: int = 30) -> int:
    """Write ``frames`` (each with color, depth, depth_scale, K, timestamp_s, as RecordedFrame) to
    ``path`` as a RealSense recording; returns how many were written.

    pyrealsense2's software device plays a D435i with a depth sensor (Z16, depth units
    ``depth_scale``) and a colour sensor (RGB8), both with the frames' intrinsics and identity
    extrinsics (depth is already on the colour grid); ``rs.recorder`` writes what they stream.
    pyrealsense2 2.59's recorder writes rosbag2 only, so ``path`` must end in ``.db3``. All frames
    share one size, K and depth scale; timestamps must increase. The file plays at the pace it was
    written (the recorder stamps arrival times); frame timestamps are the frames' own.
    """
    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"{path}: pyrealsense2's recorder writes rosbag2 .db3 files; name the output *.db3")
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise ValueError(f"{path}: no frames to write")
    if first.depth.ndim != 2:
        raise ValueError(f"frame 0: depth expected (H, W), got {first.depth.shape}")
    _check_frame(first, 0, first)
    K = np.asarray(first.K, dtype=np.float64)
    if K.shape != (3, 3) or K[0, 1] != 0 or not first.depth_scale > 0:
        raise ValueError(f"frame 0: K expected (3, 3) without skew and depth_scale > 0, got {K} and {first.depth_scale}")
    intrinsics = rs.intrinsics()
    intrinsics.height, intrinsics.width = first.depth.shape
    intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    intrinsics.model, intrinsics.coeffs = rs.distortion.none, [0.0] * 5
    path.unlink(missing_ok=True)
    device = rs.software_device()
    device.register_info(rs.camera_info.name, "recompose write_realsense_recording")
    depth_sensor, color_sensor = device.add_sensor("Stereo Module"), device.add_sensor("RGB Camera")
    depth_profile = depth_sensor.add_video_stream(_video_stream(rs.stream.depth, 0, rs.format.z16, 2, intrinsics, fps))
    color_profile = color_sensor.add_video_stream(_video_stream(rs.stream.color, 1, rs.format.rgb8, 3, intrinsics, fps))
    depth_sensor.add_read_only_option(rs.option.depth_units, float(first.depth_scale))
    identity = rs.extrinsics()
    identity.rotation, identity.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(color_profile, identity)
    recorder = rs.recorder(str(path), device)
    sink = rs.frame_queue(1)
    written, last_ms, complete = 0, -np.inf, False
    try:
        for sensor, profile in ((depth_sensor, depth_profile), (color_sensor, color_profile)):
            sensor.open(profile)
            sensor.start(sink)
        for index, frame in enumerate(itertools.chain([first], frames)):
            if index:
                _check_frame(frame, index, first)
            timestamp_ms = frame.timestamp_s * 1000.0
            if not timestamp_ms > last_ms:
                raise ValueError(f"frame {index}: timestamp {frame.timestamp_s} s does not increase")
            last_ms = timestamp_ms
            for sensor, profile, pixels in ((depth_sensor, depth_profile, frame.depth),
                                            (color_sensor, color_profile, frame.color)):
                image = rs.software_video_frame()
                image.pixels = np.ascontiguousarray(pixels)
                image.bpp = pixels.itemsize * (3 if pixels.ndim == 3 else 1)
                image.stride = image.bpp * pixels.shape[1]
                image.timestamp, image.domain = timestamp_ms, rs.timestamp_domain.global_time
                image.frame_number, image.profile = index, profile.as_video_stream_profile()
                sensor.on_video_frame(image)
            written += 1
        complete = True
    finally:
        for sensor in (depth_sensor, color_sensor):
            sensor.stop()
            sensor.close()
        del recorder  # the recorder writes the file out when destroyed
        if not complete:
            path.unlink(missing_ok=True)
    return written
