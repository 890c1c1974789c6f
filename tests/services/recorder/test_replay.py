"""Replaying a recording onto a real Zenoh router on loopback: the recorded payloads, keys, order and pace."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from common.codec import encode
from common.messages import NavGoal, RGBDFrame, ScanDone
from services.recorder.foxglove import FoxgloveConfig, foxglove_messages
from services.recorder.recording import McapRecording, recorded_messages
from services.recorder.replay import ReplayError, recording_info, replay


def _record(path, groups: int = 3, gap_s: float = 0.0):
    """A recording of ``groups`` flushed groups (a frame, a goal; the last ends with ScanDone), with
    their Foxglove channels and ``gap_s`` between messages; the raw (key, payload) pairs in order, and
    the file's size after each group's flush."""
    recording = McapRecording(path, chunk_size=1 << 16)
    recording.add_metadata("recompose", {"robot": "r1", "scan": "s1"})
    raw, sizes, seq = [], [], 0
    for group in range(groups):
        batch = [("sensor/rgbd", RGBDFrame(width=32, height=24, color=np.full((24, 32, 3), group, np.uint8),
                                           depth=np.full((24, 32), 1000 + group, np.uint16))),
                 ("nav/goal", NavGoal(iteration=group, path=np.zeros((0, 2))))]
        if group == groups - 1:
            batch.append(("scan/done", ScanDone(iterations=groups)))
        for topic, msg in batch:
            msg.stamped("r1", "s1", seq)
            seq += 1
            payload = encode(msg)
            log_time_ns = recording.write(f"recompose/r1/{topic}", msg, payload)
            for fox_topic, message in foxglove_messages("r1", msg, FoxgloveConfig()):
                recording.write_protobuf(fox_topic, message, log_time_ns=log_time_ns, publish_time_ns=log_time_ns)
            raw.append((f"recompose/r1/{topic}", payload))
            time.sleep(gap_s)
        recording.flush()
        sizes.append(path.stat().st_size)
    return recording, raw, sizes


class _Listener:
    """Every sample under ``recompose/r1/**`` a client session of the router receives, in order."""

    def __init__(self, session):
        self.samples: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber("recompose/r1/**", self._on_sample)

    def _on_sample(self, sample):
        with self._lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def wait_for(self, count: int, timeout_s: float = 20.0) -> list[tuple[str, bytes]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(self.samples) < count:
            time.sleep(0.05)
        time.sleep(0.2)  # nothing more must come
        with self._lock:
            return list(self.samples)


@pytest.fixture
def publisher_session(router):
    from common.config import TransportConfig
    from common.transport import open_session

    session = open_session(TransportConfig(connect=[router.endpoint]))
    yield session
    session.close()


def test_replay_reproduces_the_payloads_in_order(tmp_path, client, publisher_session):
    path = tmp_path / "recording.mcap"
    recording, raw, _ = _record(path)
    recording.close()
    info = recording_info(path)
    assert (info.complete, info.messages, info.identity) == (True, len(raw), {"robot": "r1", "scan": "s1"})
    listener = _Listener(client)
    time.sleep(0.5)  # let the subscription reach the router
    progress = []
    published = replay(publisher_session, path, speed=math.inf, on_message=lambda done, m: progress.append(done))
    assert published == len(raw) == 7 and progress == list(range(1, 8))
    assert listener.wait_for(len(raw)) == raw  # every payload, byte for byte, on its key, in order


def test_a_file_cut_short_replays_its_complete_prefix(tmp_path, client, publisher_session):
    path = tmp_path / "recording.mcap"
    recording, raw, sizes = _record(path)
    recording.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:(sizes[1] + sizes[2]) // 2])  # the last group's chunk cut short
    info = recording_info(cut)
    assert (info.complete, info.messages) == (False, None)
    listener = _Listener(client)
    time.sleep(0.5)
    assert replay(publisher_session, cut, speed=math.inf) == 4
    assert listener.wait_for(4) == raw[:4]


def test_a_recording_in_two_segments_replays_both_in_order(tmp_path, client, publisher_session):
    first = tmp_path / "recording.mcap"
    recording, raw, sizes = _record(first)
    recording.close()
    whole = first.read_bytes()
    first.write_bytes(whole[:sizes[0]])  # the recorder died after the first group, cut short
    second, later, _ = _record(tmp_path / "recording.1.mcap", groups=2)  # its restart's segment
    second.close()
    info = recording_info(first)
    assert (info.complete, info.messages, info.segments) == (False, None, 2)
    assert info.identity == {"robot": "r1", "scan": "s1"}, "the identity of a segment cut short is read from its head"
    listener = _Listener(client)
    time.sleep(0.5)
    expected = raw[:2] + later
    assert replay(publisher_session, first, speed=math.inf) == len(expected) == 7
    assert listener.wait_for(len(expected)) == expected


def test_replay_keeps_the_recorded_pace(tmp_path, publisher_session):
    path = tmp_path / "recording.mcap"
    recording, _, _ = _record(path, groups=2, gap_s=0.05)
    recording.close()
    log_times = [m.log_time_ns for m in recorded_messages(path)]
    now = [100.0]
    waits: list[float] = []

    def sleep(seconds: float) -> None:
        waits.append(seconds)
        now[0] += seconds

    replay(publisher_session, path, speed=2.0, clock=lambda: now[0], sleep=sleep)
    assert len(waits) == len(log_times) - 1  # no wait before the first
    assert sum(waits) == pytest.approx((log_times[-1] - log_times[0]) / 1e9 / 2.0, abs=1e-6)
    assert waits[0] == pytest.approx((log_times[1] - log_times[0]) / 1e9 / 2.0, abs=1e-6)


def test_bad_recordings_are_refused(tmp_path, publisher_session):
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_bytes(b"just some text, not a recording")
    with pytest.raises(ReplayError, match="not an MCAP file"):
        replay(publisher_session, not_mcap)
    empty = tmp_path / "empty.mcap"
    McapRecording(empty).close()
    with pytest.raises(ReplayError, match="holds no recompose messages"):
        replay(publisher_session, empty)
    with pytest.raises(ValueError, match="speed"):
        replay(publisher_session, empty, speed=0.0)
    damaged = tmp_path / "damaged.mcap"
    recording, _, _ = _record(damaged, groups=2)
    recording.close()
    with open(damaged, "rb") as stream:
        second = make_reader(stream).get_summary().chunk_indexes[1]
    data = bytearray(damaged.read_bytes())
    middle = second.chunk_start_offset + second.chunk_length // 2
    data[middle:middle + 64] = bytes(64)  # zeros over the middle of the second group's chunk
    damaged.write_bytes(bytes(data))
    with pytest.raises(ReplayError, match="unreadable after 2 messages"):
        replay(publisher_session, damaged, speed=math.inf)
