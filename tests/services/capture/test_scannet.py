"""ScanNet ``.sens`` reading and writing: exact round trips, the published byte layout checked by
hand, colour resized onto the depth grid, and damaged or foreign files refused with RecordingError."""

from __future__ import annotations

import struct
import tempfile
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.capture.recordings import RecordedFrame, RecordingError, open_recording
from services.capture.recordings.scannet import (
    ColorCompression,
    DepthCompression,
    SensRecording,
    image_size,
    write_sens,
)

DEPTH_W, DEPTH_H = 64, 48
K = np.array([[50.0, 0.0, 31.5], [0.0, 52.0, 23.5], [0.0, 0.0, 1.0]])
LOST = 2
"""The fixture frame written without a pose."""


def _pose(index: int) -> np.ndarray:
    """A rigid camera-to-world pose, rounded to float32 as the file stores it."""
    angle = 0.3 * index
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [0.5 * index, -0.25, 1.5]
    return T.astype(np.float32).astype(np.float64)


def _frames(count: int = 4, smooth: bool = False, seed: int = 0) -> list[RecordedFrame]:
    """``count`` frames on the 64x48 depth grid: random (or smooth, JPEG-friendly) colour, random
    depth with holes, a pose on every frame but :data:`LOST`."""
    rng = np.random.default_rng(seed)
    frames = []
    for index in range(count):
        if smooth:
            v, u = np.mgrid[0:DEPTH_H, 0:DEPTH_W]
            color = np.stack([u * 4, v * 5, (u + v + 20 * index) * 2], axis=-1).clip(0, 255).astype(np.uint8)
        else:
            color = rng.integers(0, 256, (DEPTH_H, DEPTH_W, 3), dtype=np.uint8)
        depth = rng.integers(0, 65536, (DEPTH_H, DEPTH_W), dtype=np.uint16)
        depth[rng.random(depth.shape) < 0.1] = 0
        frames.append(
            RecordedFrame(
                color=color,
                depth=depth,
                depth_scale=0.001,
                K=K,
                timestamp_s=index * 33_333 / 1e6,
                T_world_cam=None if index == LOST else _pose(index),
            )
        )
    return frames


def _read(path: Path) -> list[RecordedFrame]:
    with SensRecording(path) as recording:
        return list(recording.frames())


@pytest.mark.parametrize("color_compression", [ColorCompression.PNG, ColorCompression.RAW])
@pytest.mark.parametrize("depth_compression", [DepthCompression.ZLIB_USHORT, DepthCompression.RAW_USHORT])
def test_lossless_round_trip_is_exact(tmp_path, color_compression, depth_compression):
    written = _frames()
    path = tmp_path / "scene.sens"
    assert write_sens(path, written, color_compression=color_compression, depth_compression=depth_compression) == 4
    with SensRecording(path) as recording:
        header = recording.header
        read = list(recording.frames())
    assert header.sensor_name == "recompose"
    assert header.color_compression == color_compression and header.depth_compression == depth_compression
    assert header.color_size == header.depth_size == (DEPTH_W, DEPTH_H)
    assert header.depth_shift == 1000.0 and header.num_frames == 4
    np.testing.assert_array_equal(header.extrinsic_depth, np.eye(4))
    assert len(read) == 4
    for index, (want, got) in enumerate(zip(written, read, strict=True)):
        assert got.color.dtype == np.uint8 and got.depth.dtype == np.uint16 and got.K.dtype == np.float64
        np.testing.assert_array_equal(got.depth, want.depth)
        np.testing.assert_array_equal(got.color, want.color)
        np.testing.assert_array_equal(got.K, K)
        assert got.depth_scale == 0.001
        assert got.timestamp_s == want.timestamp_s
        if index == LOST:
            assert got.T_world_cam is None
        else:
            assert got.T_world_cam.dtype == np.float64
            np.testing.assert_array_equal(got.T_world_cam, want.T_world_cam)


def test_jpeg_colour_comes_back_within_tolerance(tmp_path):
    written = _frames(smooth=True)
    path = tmp_path / "scene.sens"
    write_sens(path, written, color_compression=ColorCompression.JPEG, jpeg_quality=95)
    read = _read(path)
    for want, got in zip(written, read, strict=True):
        error = np.abs(got.color.astype(int) - want.color.astype(int))
        assert error.mean() < 2.0 and error.max() < 40
        np.testing.assert_array_equal(got.depth, want.depth)
    # RGB, not OpenCV's BGR: the blue channel is the one growing with the frame index.
    assert read[3].color[..., 2].mean() > read[0].color[..., 2].mean() + 50


def test_colour_larger_than_depth_comes_back_on_the_depth_grid(tmp_path):
    written = _frames()
    for frame in written:  # 2x2 blocks, so that the 2x enlargement and its area average are exact
        frame.color = np.repeat(np.repeat(frame.color[::2, ::2], 2, axis=0), 2, axis=1)
    path = tmp_path / "scene.sens"
    write_sens(path, written, color_size=(2 * DEPTH_W, 2 * DEPTH_H), color_compression=ColorCompression.PNG)
    with SensRecording(path) as recording:
        header = recording.header
        read = list(recording.frames())
    assert header.color_size == (128, 96) and header.depth_size == (64, 48)
    np.testing.assert_allclose(header.intrinsic_color[:3, :3], np.diag([2.0, 2.0, 1.0]) @ K, rtol=1e-6)
    for want, got in zip(written, read, strict=True):
        assert got.color.shape == (DEPTH_H, DEPTH_W, 3)
        np.testing.assert_array_equal(got.color, want.color)
        np.testing.assert_array_equal(got.K, K)


def test_scannet_like_unequal_aspect_colour_is_resized_onto_depth(tmp_path):
    """ScanNet's 1296x968 colour over 640x480 depth, scaled down: the two aspect ratios differ."""
    written = _frames(count=1, smooth=True)
    path = tmp_path / "scene.sens"
    write_sens(path, written, color_size=(130, 97), color_compression=ColorCompression.JPEG)
    (got,) = _read(path)
    assert got.color.shape == (DEPTH_H, DEPTH_W, 3)
    assert np.abs(got.color.astype(int) - written[0].color.astype(int)).mean() < 4.0
    np.testing.assert_array_equal(got.K, K)


def _matrix(rows) -> bytes:
    """A 4x4 matrix the way sensorData.h writes an ml::mat4f: 16 float32, row after row."""
    return b"".join(struct.pack("<4f", *row) for row in rows)


NAME = b"StructureSensor"
INTRINSIC = [[577.5, 0.0, 319.5, 0.0], [0.0, 578.25, 239.5, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
IDENTITY = np.eye(4).tolist()
POSE = [[0.0, -1.0, 0.0, 1.25], [1.0, 0.0, 0.0, -2.5], [0.0, 0.0, 1.0, 0.75], [0.0, 0.0, 0.0, 1.0]]
COLOR = np.arange(3 * 2 * 3, dtype=np.uint8).reshape(2, 3, 3) * 13
DEPTH = np.array([[0, 1, 0x0102], [1000, 0xFFFF, 4242]], dtype=np.uint16)


def _hand_built(color_type: int = 0) -> bytes:
    """A one-frame, 3x2 .sens file of raw_ushort depth and raw (0) or PNG (1) colour, packed field
    by field from the published layout, independently of write_sens."""
    header = (
        struct.pack("<I", 4)
        + struct.pack("<Q", len(NAME))
        + NAME
        + _matrix(INTRINSIC)  # colour intrinsics
        + _matrix(IDENTITY)  # colour extrinsics
        + _matrix(INTRINSIC)  # depth intrinsics
        + _matrix(IDENTITY)  # depth extrinsics
        + struct.pack("<i", color_type)  # colour: raw or png
        + struct.pack("<i", 0)  # depth: raw_ushort
        + struct.pack("<IIII", 3, 2, 3, 2)  # colour width, height; depth width, height
        + struct.pack("<f", 1000.0)  # depth shift
        + struct.pack("<Q", 1)  # frames
    )
    color = COLOR.tobytes() if color_type == 0 else cv2.imencode(".png", COLOR[..., ::-1])[1].tobytes()  # RGB; OpenCV encodes BGR
    depth = b"".join(struct.pack("<H", int(value)) for value in DEPTH.ravel())
    frame = _matrix(POSE) + struct.pack("<QQQQ", 1_500_000, 1_500_123, len(color), len(depth)) + color + depth
    return header + frame + struct.pack("<Q", 0)  # no IMU frames


@pytest.mark.parametrize("color_type", [0, 1], ids=["raw", "png"])
def test_hand_built_file_reads_field_by_field(tmp_path, color_type):
    data = _hand_built(color_type)
    if color_type == 0:
        assert len(data) == 4 + 8 + len(NAME) + 4 * 64 + 4 + 4 + 16 + 4 + 8 + 64 + 32 + 18 + 12 + 8
    path = tmp_path / "hand.sens"
    path.write_bytes(data)
    with SensRecording(path) as recording:
        header = recording.header
        (frame,) = recording.frames()
    assert header.sensor_name == "StructureSensor"
    np.testing.assert_array_equal(header.intrinsic_depth, INTRINSIC)
    assert header.color_compression == color_type and header.depth_compression == DepthCompression.RAW_USHORT
    assert header.color_size == (3, 2) and header.depth_size == (3, 2) and header.depth_shift == 1000.0
    np.testing.assert_array_equal(frame.color, COLOR)
    np.testing.assert_array_equal(frame.depth, DEPTH)
    np.testing.assert_array_equal(frame.K, [[577.5, 0.0, 319.5], [0.0, 578.25, 239.5], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(frame.T_world_cam, POSE)  # row-major: the translation is the last column
    assert frame.timestamp_s == 1.5  # the colour timestamp, microseconds
    assert frame.depth_scale == 0.001


def test_writer_produces_the_hand_built_bytes(tmp_path):
    K_3x3 = np.array(INTRINSIC)[:3, :3]
    frame = RecordedFrame(COLOR, DEPTH, 0.001, K_3x3, 1.5, np.array(POSE))
    path = tmp_path / "written.sens"
    write_sens(
        path, [frame], sensor_name="StructureSensor", color_compression=ColorCompression.RAW, depth_compression=DepthCompression.RAW_USHORT
    )
    want = bytearray(_hand_built())
    # The writer stamps depth with the colour time; the depth timestamp sits before the two sizes,
    # the 18 colour and 12 depth bytes and the IMU count.
    depth_timestamp = len(want) - 8 - 12 - 18 - 16 - 8
    want[depth_timestamp : depth_timestamp + 8] = struct.pack("<Q", 1_500_000)
    assert path.read_bytes() == bytes(want)


def _fixture_bytes(count: int = 2, **write_options) -> bytes:
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "f.sens"
        write_sens(path, _frames(count), **write_options)
        return path.read_bytes()


HEADER_BYTES = 4 + 8 + len(b"recompose") + 4 * 64 + 36
TAIL = HEADER_BYTES - 36
"""Offset of the compression types, after the matrices."""


def _frame_sizes(data: bytes, offset: int) -> tuple[int, int]:
    return struct.unpack_from("<QQ", data, offset + 80)


def _patched(data: bytes, offset: int, fmt: str, *values) -> bytes:
    """``data`` with ``values`` packed as ``fmt`` at ``offset``."""
    patched = bytearray(data)
    struct.pack_into(fmt, patched, offset, *values)
    return bytes(patched)


def _expect_error(tmp_path, data: bytes, *words: str) -> RecordingError:
    path = tmp_path / "bad.sens"
    path.write_bytes(data)
    with pytest.raises(RecordingError) as caught:
        _read(path)
    message = str(caught.value)
    assert str(path) in message
    for word in words:
        assert word in message, message
    return caught.value


def test_truncated_files_raise_at_every_kind_of_cut(tmp_path):
    data = _fixture_bytes(3)
    color0, depth0 = _frame_sizes(data, HEADER_BYTES)
    frame1 = HEADER_BYTES + 96 + color0 + depth0
    color1, _ = _frame_sizes(data, frame1)
    cuts = {
        0: "bytes",
        3: "bytes",
        11: "bytes",
        60: "bytes",
        HEADER_BYTES - 1: "",
        HEADER_BYTES + 40: "frames",  # in frame 0's header: fewer bytes than 3 frame headers
        HEADER_BYTES + 96 + color0 // 2: "frame 0",  # in frame 0's colour
        frame1 + 50: "frame 1",  # in frame 1's header
        frame1 + 96 + color1 + 5: "frame 1",  # in frame 1's depth
        len(data) - 9: "frame 2",  # the last byte of the last frame
    }
    for cut, word in cuts.items():
        started = time.monotonic()
        _expect_error(tmp_path, data[:cut], word)
        assert time.monotonic() - started < 1.0
    path = tmp_path / "cut.sens"
    path.write_bytes(data[: frame1 + 96 + color1 + 5])
    with SensRecording(path) as recording:
        frames = recording.frames()
        assert next(frames).depth.shape == (DEPTH_H, DEPTH_W)  # frames before the cut still come out
        with pytest.raises(RecordingError, match="frame 1"):
            next(frames)
    path.write_bytes(data[:-8])  # only the trailing IMU count is missing: the frames are whole
    assert len(_read(path)) == 3


@pytest.mark.parametrize(
    "content",
    [b"", b"\x00" * 1000, b"hello, world\n" * 100, cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))[1].tobytes()],
    ids=["empty", "zeros", "text", "png"],
)
def test_foreign_bytes_are_refused(tmp_path, content):
    _expect_error(tmp_path, content)


def test_random_bytes_are_refused(tmp_path):
    _expect_error(tmp_path, np.random.default_rng(1).integers(0, 256, 100_000, dtype=np.uint8).tobytes())


BAD_HEADERS = {
    "version 3": (0, "<I", 3, "version"),
    "a 1 TiB name": (4, "<Q", 1 << 40, "sensor name"),
    "occi depth": (TAIL + 4, "<i", 2, "occi_ushort"),
    "unknown colour": (TAIL, "<i", -1, "unknown"),
    "colour type 7": (TAIL, "<i", 7, "not a ScanNet type"),
    "colour 9000 wide": (TAIL + 8, "<I", 9000, "9000x48"),
    "depth 0 high": (TAIL + 20, "<I", 0, "64x0"),
    "depth shift 0": (TAIL + 24, "<f", 0.0, "depth shift"),
    "depth shift NaN": (TAIL + 24, "<f", float("nan"), "depth shift"),
    "10^12 frames": (TAIL + 28, "<Q", 10**12, "frames"),
    "fx NaN": (12 + 9 + 128, "<f", float("nan"), "intrinsics"),
    "frame 0 colour of 2^63 bytes": (HEADER_BYTES + 80, "<Q", 1 << 63, "frame 0's colour"),
    "frame 0 depth of 100 MiB": (HEADER_BYTES + 88, "<Q", 100 << 20, "frame 0's depth"),
}


@pytest.mark.parametrize("offset, fmt, value, words", BAD_HEADERS.values(), ids=BAD_HEADERS.keys())
def test_inconsistent_header_fields_are_refused(tmp_path, offset, fmt, value, words):
    _expect_error(tmp_path, _patched(_fixture_bytes(), offset, fmt, value), words)


def test_inconsistent_frame_payloads_are_refused(tmp_path):
    data = _fixture_bytes(color_compression=ColorCompression.JPEG)
    color0, depth0 = _frame_sizes(data, HEADER_BYTES)
    colour_at = HEADER_BYTES + 96
    jpeg = data[colour_at : colour_at + color0]
    sof = jpeg.index(b"\xff\xc0")
    assert image_size(jpeg) == (DEPTH_W, DEPTH_H)
    # A JPEG claiming 60000x60000 pixels is refused before the decoder would allocate 10 GB.
    _expect_error(tmp_path, _patched(data, colour_at + sof + 5, ">HH", 60000, 60000), "frame 0", "60000x60000")
    # A well-formed JPEG of the wrong size.
    small = cv2.imencode(".jpg", np.zeros((24, 32, 3), np.uint8))[1].tobytes()
    swapped = data[:colour_at - 16] + struct.pack("<Q", len(small)) + data[colour_at - 8 : colour_at] + small + data[colour_at + color0 :]
    _expect_error(tmp_path, swapped, "frame 0", "32x24")
    # Depth that is not zlib, and zlib that inflates to the wrong size.
    depth_at = colour_at + color0
    _expect_error(tmp_path, data[:depth_at] + b"\x00" * depth0 + data[depth_at + depth0 :], "frame 0", "zlib")
    short = zlib.compress(b"\x00" * 100)
    resized = _patched(data, HEADER_BYTES + 88, "<Q", len(short))
    _expect_error(tmp_path, resized[:depth_at] + short + resized[depth_at + depth0 :], "frame 0", "6144")
    # A zlib stream that inflates to the full image but lacks its checksum: cut, not whole.
    unchecked = _patched(data, HEADER_BYTES + 88, "<Q", depth0 - 4)
    _expect_error(tmp_path, unchecked[:depth_at + depth0 - 4] + data[depth_at + depth0 :], "frame 0", "cut short")
    # Raw colour of the wrong byte count.
    raw = _fixture_bytes(color_compression=ColorCompression.RAW)
    _expect_error(tmp_path, _patched(raw, TAIL + 8, "<I", DEPTH_W - 1), "frame 0", "raw colour")


def test_non_rigid_and_nan_poses_read_as_none(tmp_path):
    data = _fixture_bytes(1)
    for index, value in ((0, 2.0), (5, float("nan")), (12, 0.5)):  # scale, NaN, a bottom row that is not 0 0 0 1
        path = tmp_path / f"pose{index}.sens"
        path.write_bytes(_patched(data, HEADER_BYTES + 4 * index, "<f", value))
        (frame,) = _read(path)
        assert frame.T_world_cam is None


def test_open_recording_and_close(tmp_path):
    path = tmp_path / "scene.sens"
    write_sens(path, _frames(2))
    recording = open_recording(path)
    assert isinstance(recording, SensRecording)
    frames = recording.frames()
    next(frames)
    recording.close()
    with pytest.raises(RecordingError, match="closed"):
        next(frames)


def test_writer_rejects_frames_that_do_not_fit(tmp_path):
    frames = _frames(2)
    frames[1].K = K * 2
    with pytest.raises(ValueError, match="frame 1"):
        write_sens(tmp_path / "a.sens", frames)
    with pytest.raises(ValueError, match="colour"):
        write_sens(tmp_path / "b.sens", [RecordedFrame(frames[0].color[:10], frames[0].depth, 0.001, K, 0.0)])
    with pytest.raises(ValueError, match="at least one frame"):
        write_sens(tmp_path / "c.sens", [])


FUZZ_SEED = _fixture_bytes(2, color_compression=ColorCompression.PNG)


@pytest.mark.timeout(60)
@settings(max_examples=100, deadline=2000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    edits=st.lists(
        st.tuples(st.integers(0, HEADER_BYTES + 96 + 40), st.integers(0, 255)), min_size=1, max_size=8
    ),
    cut=st.one_of(st.none(), st.integers(0, len(FUZZ_SEED))),
)
def test_corrupted_headers_give_recording_errors_or_valid_frames(tmp_path, edits, cut):
    data = bytearray(FUZZ_SEED)
    for offset, value in edits:
        data[offset] = value
    path = tmp_path / "fuzz.sens"
    path.write_bytes(bytes(data[:cut]))
    try:
        frames = _read(path)
    except RecordingError as error:
        assert str(path) in str(error)
        return
    for frame in frames:
        assert frame.color.dtype == np.uint8 and frame.color.shape == (*frame.depth.shape, 3)
        assert frame.depth.dtype == np.uint16 and frame.depth.ndim == 2
        assert frame.K.shape == (3, 3) and np.isfinite(frame.K).all()
        assert np.isfinite(frame.depth_scale) and frame.depth_scale > 0
        assert frame.T_world_cam is None or (frame.T_world_cam.shape == (4, 4) and np.isfinite(frame.T_world_cam).all())
