"""MCAP recording: written, flushed, and read back with the mcap reader."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from planner_rooms import room_grid, room_layout, scene_state

from common.codec import decode, encode
from common.geometry import camera_pose, make_pose
from common.messages import (
    LocalisationCorrection,
    NavGoal,
    ObjectState,
    PlacedObject,
    Recomposition,
    RGBDFrame,
    RobotPose,
    ViewDone,
)
from common.obb import OBB
from services.recorder.foxglove import CHANNELS, FoxgloveConfig, foxglove_messages
from services.recorder.recording import (
    SCAN_METADATA,
    McapRecording,
    recorded_messages,
    recording_identity,
    schema_text,
    segment_path,
    segment_paths,
)


def _stamped(msg, seq):
    return msg.stamped("r1", "s1", seq)


def test_messages_come_back_with_schemas_and_channels(tmp_path):
    path = tmp_path / "recording.mcap"
    recording = McapRecording(path)
    goals = [_stamped(NavGoal(iteration=i, target=RobotPose(i, 0.0, 0.0), path=np.zeros((2, 2))), i) for i in range(3)]
    frame = _stamped(RGBDFrame(color=np.zeros((4, 5, 3), np.uint8), depth=np.ones((4, 5), np.uint16)), 0)
    for goal in goals:
        recording.write("recompose/r1/nav/goal", goal, encode(goal))
    recording.write("recompose/r1/sensor/rgbd", frame, encode(frame))
    recording.close()
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert sorted(c.topic for c in summary.channels.values()) == ["recompose/r1/nav/goal", "recompose/r1/sensor/rgbd"]
        assert sorted(s.name for s in summary.schemas.values()) == ["NavGoal", "RGBDFrame"]
        assert {s.encoding for s in summary.schemas.values()} == {"msgpack"}
        messages = list(reader.iter_messages())
    assert len(messages) == 4
    back = [decode(m.data, NavGoal) for s, c, m in messages if c.topic.endswith("nav/goal")]
    assert [g.iteration for g in back] == [0, 1, 2] and back[2].target.x == 2.0
    assert [m.sequence for s, c, m in messages if s.name == "NavGoal"] == [0, 1, 2]
    schema = json.loads(next(s for s, c, m in messages if s.name == "RGBDFrame").data)
    assert schema["type"] == "RGBDFrame" and "depth" in schema["fields"] and "seq" in schema["header"]


def test_a_flushed_recording_survives_a_crash(tmp_path):
    path = tmp_path / "recording.mcap"
    recording = McapRecording(path)
    goal = _stamped(NavGoal(iteration=5), 0)
    recording.write("recompose/r1/nav/goal", goal, encode(goal))
    recording.flush()  # what the service's one-second timer does; then the process dies
    messages = list(recorded_messages(path))
    assert [(m.topic, m.type_name) for m in messages] == [("recompose/r1/nav/goal", "NavGoal")]
    assert decode(messages[0].payload, NavGoal).iteration == 5
    recording.close()
    assert len(list(recorded_messages(path))) == 1


def _segment(path, scan, iterations, *, close=True):
    recording = McapRecording(path)
    recording.add_metadata(SCAN_METADATA, {"robot": "r1", "scan": scan})
    for iteration in iterations:
        goal = _stamped(NavGoal(iteration=iteration), iteration)
        recording.write("recompose/r1/nav/goal", goal, encode(goal))
    recording.flush()
    if close:
        recording.close()
    return recording


def test_segments_are_read_in_order_from_the_first_or_its_directory(tmp_path):
    first = tmp_path / "recording.mcap"
    assert segment_path(first, 2) == tmp_path / "recording.2.mcap" and segment_paths(tmp_path) == []
    crashed = _segment(first, "s1", [0, 1], close=False)  # a recorder killed mid-scan: no summary
    _segment(segment_path(first, 1), "s1", [2, 3])
    _segment(segment_path(first, 3), "s1", [9])  # after a gap: no segment of this recording
    assert segment_paths(first) == [first, tmp_path / "recording.1.mcap"] == segment_paths(tmp_path)
    for recording in (first, tmp_path):
        assert [decode(m.payload, NavGoal).iteration for m in recorded_messages(recording)] == [0, 1, 2, 3]
    assert [decode(m.payload, NavGoal).iteration for m in recorded_messages(segment_path(first, 1))] == [2, 3]
    assert recording_identity(first) == {"robot": "r1", "scan": "s1"}, "read from a segment cut short too"
    assert recording_identity(tmp_path / "nothing.mcap") == {}
    crashed.close()
    with pytest.raises(FileNotFoundError, match="no such recording"):
        list(recorded_messages(tmp_path / "elsewhere"))


def test_schema_lists_the_fields():
    schema = json.loads(schema_text(NavGoal))
    assert schema["version"] == 1 and set(schema["fields"]) == {"iteration", "target", "camera_pitch", "path", "reason"}


def _scan_messages():
    """One of each message the Foxglove channels draw, as a scan publishes them (key, message)."""
    frame = RGBDFrame(width=64, height=48, color=np.full((48, 64, 3), 200, np.uint8),
                      depth=np.full((48, 64), 1500, np.uint16),
                      T_world_cam=camera_pose(np.array([1.0, 2.0, 1.3]), 0.0, 0.0))
    box = OBB.from_yaw([1.0, 1.5, 0.4], 0.0, [1.8, 0.9, 0.8])
    objects = [ObjectState(id=4, points=np.zeros((30, 3), np.float32)), ObjectState(id=5, points=np.ones((12, 3),
                                                                                                         np.float32))]
    correction = LocalisationCorrection(iteration=0, T_map_odom=make_pose(np.eye(3), np.array([0.5, -0.2, 0.0])))
    return [("sensor/rgbd", frame), ("nav/goal", NavGoal(iteration=0, path=np.zeros((0, 2)))),
            ("sensor/view", ViewDone(iteration=0, T_world_cam=frame.T_world_cam)),
            ("localisation/correction", correction),
            ("fusion/state", scene_state(0, room_grid(4.0, 3.0), room_layout(4.0, 3.0), objects, RobotPose())),
            ("recomposition", Recomposition(iteration=0, layout=room_layout(4.0, 3.0), objects=[
                PlacedObject(id=4, category="sofa", cad_id="sofa_000", translation=box.center, obb=box)]))]


def _record_scan(path, flush_each: bool = False):
    """A recording of :func:`_scan_messages` with their Foxglove channels, as the recorder writes it;
    the raw (topic, payload) pairs in order."""
    recording = McapRecording(path, chunk_size=4096)
    raw = []
    for seq, (topic, msg) in enumerate(_scan_messages()):
        msg = _stamped(msg, seq)
        payload = encode(msg)
        log_time_ns = recording.write(f"recompose/r1/{topic}", msg, payload)
        for fox_topic, message in foxglove_messages("r1", msg, FoxgloveConfig()):
            recording.write_protobuf(fox_topic, message, log_time_ns=log_time_ns,
                                     publish_time_ns=int(msg.header.stamp * 1e9))
        raw.append((f"recompose/r1/{topic}", payload))
        if flush_each:
            recording.flush()
    return recording, raw


def test_foxglove_channels_decode_from_their_own_schemas(tmp_path, foxglove_channels):
    path = tmp_path / "recording.mcap"
    recording, raw = _record_scan(path)
    recording.close()
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    protobuf = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()
                if c.message_encoding == "protobuf"}
    assert sorted(protobuf) == sorted(f"/foxglove/r1/{name}" for name in CHANNELS)
    assert {s.encoding for s in protobuf.values()} == {"protobuf"}
    assert protobuf["/foxglove/r1/objects/cloud"].name == "foxglove.PointCloud"
    assert {c.message_encoding for c in summary.channels.values()} == {"protobuf", "msgpack"}
    channels = foxglove_channels(path)
    (color,) = channels["/foxglove/r1/camera/color"]
    assert cv2.imdecode(np.frombuffer(color.data, np.uint8), cv2.IMREAD_COLOR).shape == (48, 64, 3)
    (depth,) = channels["/foxglove/r1/camera/depth"]
    assert (depth.width, depth.height) == (64, 48) and np.frombuffer(depth.data, "<u2")[100] == 1500
    (cloud,) = channels["/foxglove/r1/objects/cloud"]
    assert len(cloud.data) // cloud.point_stride == 42
    (grid,) = channels["/foxglove/r1/map/occupancy"]
    assert grid.column_count == 92 and len(grid.data) // grid.row_stride == 72
    camera, odom = channels["/foxglove/r1/tf"]
    assert (camera.child_frame_id, camera.translation.x, camera.translation.y, camera.translation.z) == (
        "camera", 1.0, 2.0, 1.3)
    assert (odom.child_frame_id, odom.translation.x, odom.translation.y) == ("odom", 0.5, -0.2)
    (scene,) = channels["/foxglove/r1/recomposition"]
    assert [e.id for e in scene.entities] == ["layout", "object/4"] and scene.entities[1].texts[0].text == "sofa 4"
    assert [e.id for u in channels["/foxglove/r1/views"] for e in u.entities] == ["goal/0", "view/0"]
    # the raw channels are as they were, and what recorded_messages reads
    assert [(m.topic, m.payload) for m in recorded_messages(path)] == raw


def test_metadata_and_attachments_come_back(tmp_path):
    path = tmp_path / "recording.mcap"
    recording = McapRecording(path)
    recording.add_metadata("recompose", {"robot": "r1", "scan": "s1"})
    recording.add_attachment("deployment.json", "application/json", b'{"robot": "r1"}')
    with pytest.raises(ValueError, match="str -> str"):
        recording.add_metadata("recompose", {"iterations": 3})
    with pytest.raises(ValueError, match="media type"):
        recording.add_attachment("deployment.json", "", b"{}")
    recording.close()
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [("recompose", {"robot": "r1", "scan": "s1"})]
        (attachment,) = reader.iter_attachments()
    assert (attachment.name, attachment.media_type, attachment.data) == ("deployment.json", "application/json",
                                                                       b'{"robot": "r1"}')


def test_a_channel_holds_one_type(tmp_path):
    frame = _stamped(RGBDFrame(width=4, height=2, color=np.zeros((2, 4, 3), np.uint8),
                               depth=np.zeros((2, 4), np.uint16)), 0)
    (_, image), (_, depth) = foxglove_messages("r1", frame, FoxgloveConfig())[:2]
    recording = McapRecording(tmp_path / "recording.mcap")
    recording.write_protobuf("/foxglove/r1/camera/color", image, log_time_ns=1, publish_time_ns=1)
    with pytest.raises(ValueError, match="holds foxglove.CompressedImage, not foxglove.RawImage"):
        recording.write_protobuf("/foxglove/r1/camera/color", depth, log_time_ns=1, publish_time_ns=1)
    recording.close()
    with pytest.raises(RuntimeError, match="closed"):
        recording.write_protobuf("/foxglove/r1/camera/color", image, log_time_ns=1, publish_time_ns=1)


def test_a_file_cut_anywhere_reads_its_complete_chunks(tmp_path):
    path = tmp_path / "recording.mcap"
    recording, raw = _record_scan(path, flush_each=True)
    recording.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    seen = set()
    for size in [*range(0, len(data), 17), len(data)]:
        cut.write_bytes(data[:size])
        messages = [(m.topic, m.payload) for m in recorded_messages(cut)]
        assert messages == raw[:len(messages)]  # a prefix, whole messages only
        seen.add(len(messages))
    assert seen == set(range(len(raw) + 1))  # every flush point is a complete prefix somewhere
