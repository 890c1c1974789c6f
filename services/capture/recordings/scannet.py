"""ScanNet ``.sens`` scans, read frame by frame (and written, for test fixtures).

The layout is the one ScanNet publishes in ``SensReader/c++/src/sensorData.h`` (``SensorData::
loadFromFile`` / ``writeHeaderToFile``, ``RGBDFrame::saveToFile``) and reads in
``SensReader/python/SensorData.py``. Every field is written with its in-memory bytes, one after
the other with no padding, on little-endian machines:

header
    ``uint32`` version (4); ``uint64`` sensor name length + that many bytes; four 4x4 ``float32``
    row-major matrices: colour intrinsics, colour extrinsics, depth intrinsics, depth extrinsics;
    ``int32`` colour compression (unknown -1, raw 0, png 1, jpeg 2); ``int32`` depth compression
    (unknown -1, raw_ushort 0, zlib_ushort 1, occi_ushort 2); ``uint32`` colour width, height,
    depth width, height; ``float32`` depth shift (depth units per metre, typically 1000);
    ``uint64`` frame count.
each frame
    4x4 ``float32`` row-major camera-to-world (all ``-inf`` where tracking was lost); ``uint64``
    colour and depth timestamps (microseconds); ``uint64`` colour and depth byte sizes; the
    colour bytes; the depth bytes.
after the frames
    ``uint64`` IMU frame count and the IMU frames (version 4); this reader does not use them.

Untrusted input: every size field is checked against fixed caps and the bytes left in the file
before anything is read or allocated, and the images inside frames are sized from their own
headers before they are decoded, so a damaged or hostile file costs bounded work and memory and
raises :class:`RecordingError`.
"""

from __future__ import annotations

import math
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import cv2
import numpy as np

from services.capture.recordings import RecordedFrame, RecordingError

SENS_VERSION = 4
"""The only version ScanNet's tools read or write (0-2 were the older ``.sensor`` files)."""
MAX_IMAGE_SIDE = 8192
"""Largest colour or depth width or height accepted, pixels."""
MAX_NAME_BYTES = 1 << 20
"""Largest sensor name accepted, bytes."""
MAX_PAYLOAD_BYTES = 64 << 20
"""Largest compressed colour or depth image of one frame accepted, bytes."""
POSE_TOLERANCE = 1e-3
"""How far a pose's rotation may be from orthonormal, and its last row from (0, 0, 0, 1), before it
is not a rigid transform (the poses are float32 from ScanNet's BundleFusion)."""

_MATRIX = struct.Struct("<16f")
_HEAD = struct.Struct("<IQ")
"""Version and sensor name length."""
_TAIL = struct.Struct("<iiIIIIfQ")
"""Compressions, colour and depth sizes, depth shift and frame count, after the four matrices."""
_FRAME = struct.Struct("<16fQQQQ")
"""Camera-to-world, colour and depth timestamps and byte sizes: the frame header."""
_FIXED_HEADER_BYTES = _HEAD.size + 4 * _MATRIX.size + _TAIL.size
"""A header without its sensor name."""


class ColorCompression(IntEnum):
    """ScanNet's ``COMPRESSION_TYPE_COLOR``."""

    UNKNOWN = -1
    RAW = 0
    PNG = 1
    JPEG = 2


class DepthCompression(IntEnum):
    """ScanNet's ``COMPRESSION_TYPE_DEPTH``."""

    UNKNOWN = -1
    RAW_USHORT = 0
    ZLIB_USHORT = 1
    OCCI_USHORT = 2


_READABLE_COLOR = (ColorCompression.RAW, ColorCompression.PNG, ColorCompression.JPEG)
_READABLE_DEPTH = (DepthCompression.RAW_USHORT, DepthCompression.ZLIB_USHORT)
"""OCCI is Occipital's proprietary codec, decodable only with its Uplink library."""


@dataclass(frozen=True)
class SensHeader:
    """The header of a ``.sens`` file."""

    sensor_name: str
    """What recorded it (e.g. ``StructureSensor``); undecodable UTF-8 replaced."""
    intrinsic_color: np.ndarray
    """(4, 4) float64 pinhole intrinsics of the colour images (K in the top-left 3x3)."""
    extrinsic_color: np.ndarray
    """(4, 4) float64; identity in ScanNet."""
    intrinsic_depth: np.ndarray
    """(4, 4) float64 pinhole intrinsics of the depth images."""
    extrinsic_depth: np.ndarray
    """(4, 4) float64 depth-to-colour transform; identity in ScanNet (already registered)."""
    color_compression: ColorCompression
    """How each frame's colour bytes are encoded."""
    depth_compression: DepthCompression
    """How each frame's depth bytes are encoded."""
    color_size: tuple[int, int]
    """Colour (width, height), pixels."""
    depth_size: tuple[int, int]
    """Depth (width, height), pixels."""
    depth_shift: float
    """Depth units per metre (1000: millimetres)."""
    num_frames: int
    """How many RGB-D frames follow the header."""


class SensRecording:
    """A ScanNet ``.sens`` file as a :class:`~services.capture.recordings.Recording`.

    The header is read and checked on opening; frames are streamed from the file as
    :meth:`frames` is iterated. Each frame is put on the **depth** pixel grid: the colour image is
    resized to the depth size (``cv2.INTER_AREA``) and ``K`` is the depth intrinsics. ScanNet's
    depth is already registered to the colour camera's view (its extrinsics are identity and its
    maintainers say no extrinsics should be applied; the two intrinsics agree up to the change of
    resolution, whose aspect ratios differ slightly: 1296x968 against 640x480), so resampling is
    enough to align them. The colour is the one resampled because averaging colour pixels is
    harmless while interpolating depth would invent values across object edges. ``T_world_cam`` is
    the frame's camera-to-world pose, or None where ScanNet marks lost tracking (``-inf``) or the
    matrix is not a rigid transform.
    """

    def __init__(self, path: Path | str):
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - held open until close()
        except OSError as error:
            raise RecordingError(f"{self.path}: cannot open: {error.strerror}") from error
        try:
            self._file_bytes = os.fstat(self._file.fileno()).st_size
            self._header, self._frames_offset = self._read_header()
        except BaseException:
            self._file.close()
            raise

    @property
    def header(self) -> SensHeader:
        """The file's header (read and checked on opening)."""
        return self._header

    def frames(self) -> Iterator[RecordedFrame]:
        """The frames in file order, each aligned on the depth grid (see the class docstring)."""
        header = self._header
        K = header.intrinsic_depth[:3, :3].copy()
        depth_scale = 1.0 / header.depth_shift
        offset = self._frames_offset
        for index in range(header.num_frames):
            fields = _FRAME.unpack(self._read_at(offset, _FRAME.size, f"frame {index}'s header"))
            offset += _FRAME.size
            timestamp_color_us, _, color_bytes, depth_bytes = fields[16:]
            color_data = self._read_payload(offset, color_bytes, f"frame {index}'s colour")
            offset += color_bytes
            depth_data = self._read_payload(offset, depth_bytes, f"frame {index}'s depth")
            offset += depth_bytes
            depth = self._decode_depth(depth_data, index)
            color = self._decode_color(color_data, index)
            if color.shape[:2] != depth.shape:
                color = cv2.resize(color, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_AREA)
            yield RecordedFrame(
                color=color,
                depth=depth,
                depth_scale=depth_scale,
                K=K.copy(),
                timestamp_s=timestamp_color_us / 1e6,
                T_world_cam=rigid_pose(np.array(fields[:16], dtype=np.float64).reshape(4, 4)),
            )

    def close(self) -> None:
        """Release the file."""
        self._file.close()

    def __enter__(self) -> SensRecording:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _error(self, what: str) -> RecordingError:
        return RecordingError(f"{self.path}: {what}")

    def _read_at(self, offset: int, size: int, what: str) -> bytes:
        """``size`` bytes at ``offset`` (callers bound ``size``); RecordingError if the file ends first."""
        if self._file.closed:
            raise self._error("the recording is closed")
        self._file.seek(offset)
        data = self._file.read(size)
        if len(data) != size:
            raise self._error(f"truncated in {what}: it needs {size} bytes at byte {offset}, the file has {len(data)}")
        return data

    def _read_payload(self, offset: int, size: int, what: str) -> bytes:
        """A frame's compressed image: ``size`` bytes at ``offset``, checked against the caps first."""
        left = self._file_bytes - offset
        if size > MAX_PAYLOAD_BYTES or size > left:
            limit = f"the {MAX_PAYLOAD_BYTES} allowed" if size > MAX_PAYLOAD_BYTES else f"the {max(left, 0)} left in the file"
            raise self._error(f"{what} is {size} bytes, more than {limit} (truncated or damaged)")
        return self._read_at(offset, size, what)

    def _read_header(self) -> tuple[SensHeader, int]:
        """The checked header and the byte offset of the first frame."""
        if self._file_bytes < _FIXED_HEADER_BYTES:
            raise self._error(
                f"not a .sens file or truncated: {self._file_bytes} bytes, a header needs at least "
                f"{_FIXED_HEADER_BYTES}"
            )
        version, name_bytes = _HEAD.unpack(self._read_at(0, _HEAD.size, "the header"))
        if version != SENS_VERSION:
            raise self._error(f"not a ScanNet .sens file of version {SENS_VERSION}: the version field reads {version}")
        if name_bytes > MAX_NAME_BYTES:
            raise self._error(f"sensor name of {name_bytes} bytes, more than the {MAX_NAME_BYTES} allowed")
        offset = _HEAD.size
        name = self._read_at(offset, name_bytes, "the sensor name").decode("utf-8", errors="replace")
        offset += name_bytes
        matrices = []
        for what in ("colour intrinsics", "colour extrinsics", "depth intrinsics", "depth extrinsics"):
            values = _MATRIX.unpack(self._read_at(offset, _MATRIX.size, f"the {what}"))
            matrices.append(np.array(values, dtype=np.float64).reshape(4, 4))
            offset += _MATRIX.size
        tail = _TAIL.unpack(self._read_at(offset, _TAIL.size, "the header"))
        offset += _TAIL.size
        color_type, depth_type, color_w, color_h, depth_w, depth_h, depth_shift, num_frames = tail

        if color_type not in _READABLE_COLOR:
            raise self._error(f"colour compression {_type_name(ColorCompression, color_type)} is not readable")
        if depth_type not in _READABLE_DEPTH:
            raise self._error(f"depth compression {_type_name(DepthCompression, depth_type)} is not readable")
        for what, (width, height) in (("colour", (color_w, color_h)), ("depth", (depth_w, depth_h))):
            if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
                raise self._error(f"{what} size {width}x{height} outside 1..{MAX_IMAGE_SIDE} pixels a side")
        if not (math.isfinite(depth_shift) and depth_shift > 0):
            raise self._error(f"depth shift {depth_shift} is not a positive number of units per metre")
        K = matrices[2][:3, :3]
        if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
            raise self._error(f"depth intrinsics are not a pinhole camera: {K.tolist()}")
        max_frames = (self._file_bytes - offset) // _FRAME.size
        if num_frames > max_frames:
            raise self._error(
                f"header announces {num_frames} frames, the {self._file_bytes - offset} bytes after it "
                f"hold at most {max_frames}"
            )
        header = SensHeader(
            sensor_name=name,
            intrinsic_color=matrices[0],
            extrinsic_color=matrices[1],
            intrinsic_depth=matrices[2],
            extrinsic_depth=matrices[3],
            color_compression=ColorCompression(color_type),
            depth_compression=DepthCompression(depth_type),
            color_size=(color_w, color_h),
            depth_size=(depth_w, depth_h),
            depth_shift=depth_shift,
            num_frames=num_frames,
        )
        return header, offset

    def _decode_color(self, data: bytes, index: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB at the header's colour size."""
        width, height = self._header.color_size
        compression = self._header.color_compression
        if compression == ColorCompression.RAW:
            if len(data) != width * height * 3:
                raise self._error(f"frame {index}: raw colour of {len(data)} bytes, {width}x{height} RGB is {width * height * 3}")
            return np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3).copy()
        size = image_size(data)
        if size != (width, height):
            found = "no PNG or JPEG image" if size is None else f"a {size[0]}x{size[1]} image"
            raise self._error(f"frame {index}: colour holds {found}, the header says {width}x{height}")
        # An EXIF orientation would turn the image off the depth grid: the pixels are taken as stored.
        bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        if bgr is None or bgr.shape != (height, width, 3):
            raise self._error(f"frame {index}: colour {compression.name} image does not decode to {width}x{height}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _decode_depth(self, data: bytes, index: int) -> np.ndarray:
        """(H, W) uint16 at the header's depth size."""
        width, height = self._header.depth_size
        expected = width * height * 2
        if self._header.depth_compression == DepthCompression.ZLIB_USHORT:
            inflater = zlib.decompressobj()
            try:
                raw = inflater.decompress(data, expected + 1)
            except zlib.error as error:
                raise self._error(f"frame {index}: depth is not a zlib stream ({error})") from error
            if not inflater.eof:
                raise self._error(f"frame {index}: depth zlib stream is cut short or inflates past {expected} bytes")
        else:
            raw = data
        if len(raw) != expected:
            raise self._error(f"frame {index}: depth of {len(raw)} bytes, {width}x{height} uint16 is {expected}")
        return np.frombuffer(raw, dtype="<u2").reshape(height, width).astype(np.uint16)


def rigid_pose(T: np.ndarray) -> np.ndarray | None:
    """``T`` (4, 4) if it is a finite rigid transform (within :data:`POSE_TOLERANCE`), else None."""
    if not np.isfinite(T).all():
        return None
    R = T[:3, :3]
    rigid = (
        np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() <= POSE_TOLERANCE
        and np.abs(R.T @ R - np.eye(3)).max() <= POSE_TOLERANCE
        and np.linalg.det(R) > 0
    )
    return T if rigid else None


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's or baseline/progressive JPEG's header, None if neither.

    Read before decoding so that a small image claiming a huge size is refused without the
    decoder allocating it.
    """
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return struct.unpack(">II", data[16:24])
    if data[:2] != b"\xff\xd8":
        return None
    position = 2
    while position + 4 <= len(data):
        if data[position] != 0xFF:
            return None
        marker = data[position + 1]
        if marker == 0xFF:  # fill byte before a marker
            position += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            position += 2
            continue
        (length,) = struct.unpack(">H", data[position + 2 : position + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
            if position + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[position + 5 : position + 9])
            return width, height
        if marker == 0xDA or length < 2:  # scan data before any frame header, or a broken length
            return None
        position += 2 + length
    return None


def _type_name(enum: type[IntEnum], value: int) -> str:
    """``value`` as ScanNet names it, for error messages."""
    try:
        return f"{enum(value).name.lower()} ({value})"
    except ValueError:
        return f"{value} (not a ScanNet type)"


def write_sens(
    path: Path | str,
    frames: Iterable[RecordedFrame],
    *,
    sensor_name: str = "recompose",
    color_size: tuple[int, int] | None = None,
    color_compression: ColorCompression = ColorCompression.JPEG,
    jpeg_quality: int = 95,
    depth_compression: DepthCompression = DepthCompression.ZLIB_USHORT,
) -> int:
    """Write ``frames`` as a ScanNet ``.sens`` file (the published layout); return the frame count.

    Made for test fixtures and for handing our recordings to ScanNet's tools. The header comes from
    the first frame: depth size, ``K`` (the depth intrinsics) and ``depth_scale`` (depth shift =
    1 / depth_scale); every frame must match it. Colour is written at ``color_size`` (width,
    height; default the depth size), resized with nearest-neighbour sampling so that an integer
    enlargement is exactly undone by the reader's area averaging; the colour intrinsics are ``K``
    scaled to that size. ``jpeg_quality`` (0-100) applies to JPEG colour. A frame without a pose is
    written the way ScanNet marks lost tracking (all ``-inf``); both of its timestamps are
    ``timestamp_s`` in whole microseconds; the IMU section is empty. ValueError for frames that do
    not fit the format.
    """
    if color_compression not in _READABLE_COLOR or depth_compression not in _READABLE_DEPTH:
        raise ValueError(f"cannot write {color_compression!r} colour or {depth_compression!r} depth")
    name = sensor_name.encode("utf-8")
    first: RecordedFrame | None = None
    count = 0
    with open(path, "wb") as out:
        for frame in frames:
            depth, color = _checked_images(frame, count)
            if first is None:
                first = frame
                depth_size = (depth.shape[1], depth.shape[0])
                color_size = color_size or depth_size
                out.write(_header_bytes(name, frame.K, depth_size, color_size, color_compression, depth_compression, 1.0 / frame.depth_scale))
            elif depth.shape != first.depth.shape or not np.array_equal(frame.K, first.K) or frame.depth_scale != first.depth_scale:
                raise ValueError(f"frame {count}: depth size, K or depth_scale differ from the first frame's")
            if color_size != depth_size:
                color = cv2.resize(color, color_size, interpolation=cv2.INTER_NEAREST)
            color_data = _encode_color(color, color_compression, jpeg_quality)
            depth_data = depth.astype("<u2").tobytes()
            if depth_compression == DepthCompression.ZLIB_USHORT:
                depth_data = zlib.compress(depth_data)
            pose = np.full((4, 4), -np.inf) if frame.T_world_cam is None else np.asarray(frame.T_world_cam)
            timestamp_us = round(frame.timestamp_s * 1e6)
            out.write(_FRAME.pack(*pose.astype(np.float32).ravel(), timestamp_us, timestamp_us, len(color_data), len(depth_data)))
            out.write(color_data + depth_data)
            count += 1
        if count == 0:
            raise ValueError("a .sens file needs at least one frame (its header comes from the first)")
        out.write(struct.pack("<Q", 0))  # IMU frame count
        out.seek(_HEAD.size + len(name) + 4 * _MATRIX.size + _TAIL.size - 8)  # the frame count
        out.write(struct.pack("<Q", count))
    return count


def _checked_images(frame: RecordedFrame, index: int) -> tuple[np.ndarray, np.ndarray]:
    """The frame's (H, W) uint16 depth and (H, W, 3) uint8 colour, ValueError if they are not."""
    depth, color = np.asarray(frame.depth), np.asarray(frame.color)
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise ValueError(f"frame {index}: depth must be (H, W) uint16, got {depth.shape} {depth.dtype}")
    if color.dtype != np.uint8 or color.shape != (*depth.shape, 3):
        raise ValueError(f"frame {index}: colour must be {(*depth.shape, 3)} uint8, got {color.shape} {color.dtype}")
    return depth, color


def _header_bytes(
    name: bytes,
    K: np.ndarray,
    depth_size: tuple[int, int],
    color_size: tuple[int, int],
    color_compression: ColorCompression,
    depth_compression: DepthCompression,
    depth_shift: float,
) -> bytes:
    """The header up to and including the frame count, written as 0 (:func:`write_sens` patches it)."""
    intrinsic_depth = np.eye(4)
    intrinsic_depth[:3, :3] = K
    scale_to_color = np.diag([color_size[0] / depth_size[0], color_size[1] / depth_size[1], 1.0, 1.0])
    matrices = (scale_to_color @ intrinsic_depth, np.eye(4), intrinsic_depth, np.eye(4))
    return b"".join(
        [
            _HEAD.pack(SENS_VERSION, len(name)),
            name,
            *(_MATRIX.pack(*np.asarray(matrix, dtype=np.float32).ravel()) for matrix in matrices),
            _TAIL.pack(color_compression, depth_compression, *color_size, *depth_size, depth_shift, 0),
        ]
    )


def _encode_color(color: np.ndarray, compression: ColorCompression, jpeg_quality: int) -> bytes:
    """(H, W, 3) uint8 RGB as a frame's colour bytes."""
    if compression == ColorCompression.RAW:
        return np.ascontiguousarray(color).tobytes()
    extension, params = (".jpg", [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]) if compression == ColorCompression.JPEG else (".png", [])
    ok, encoded = cv2.imencode(extension, cv2.cvtColor(color, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"OpenCV could not encode the colour as {extension}")
    return encoded.tobytes()
