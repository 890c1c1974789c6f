"""Re-publishing a recorded scan onto Zenoh (``recompose replay``, docs/recordings.md).

A scan's ``recording.mcap`` holds every message as it travelled (services.recorder.recording), with
the segments a restarted recorder wrote after it. :func:`replay` puts each raw payload back on the
key it was recorded from, byte for byte, in file order segment after segment, at the pace it was recorded (the gaps between log times, divided by ``speed``), so any
subscriber — a viewer, the monitor, a service under test — sees the scan again. The Foxglove
channels are not re-published (they are no wire messages). A file cut short by a crash replays
its complete chunks; a damaged one replays up to the damage and then raises :class:`ReplayError`.

Every key goes reliably with congestion control BLOCK (a replay has no scan loop a full network
could stall, and a frame dropped on the way would be a gap the recording does not have) and at
one priority, so that subscribers get the messages in the recorded order across topics too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from mcap.reader import make_reader

from common import keys
from services.recorder.recording import (
    ENCODING,
    SCAN_METADATA,
    RecordedMessage,
    recorded_messages,
    recording_identity,
    segment_paths,
)

MAGIC = b"\x89MCAP0\r\n"
"""The first and last 8 bytes of an MCAP file (the last only when it was closed)."""


class ReplayError(ValueError):
    """A recording that cannot be replayed (not an MCAP file, damaged, nothing of ours in it)."""


@dataclass
class RecordingInfo:
    """What a recording says about itself before it is read through."""

    complete: bool
    """It was closed properly (summary and footer written); False: cut short, e.g. by a crash."""
    messages: int | None
    """Raw messages it holds (from its summary); None when cut short (no summary)."""
    identity: dict[str, str] = field(default_factory=dict)
    """Its ``recompose`` metadata record (robot, scan, version, ...); {} when absent."""
    segments: int = 1
    """The files it spans (a recorder restarted mid-scan writes the next segment)."""


def recording_info(path: Path) -> RecordingInfo:
    """The summary of the recording whose first segment is ``path``, over all its segments: complete
    (every segment closed properly) or cut short, raw message count (None when a segment has no
    summary), and the first segment's identity.

    Raises :class:`ReplayError` when a segment is no MCAP file or its summary is damaged.
    """
    path = Path(path)
    infos = [_segment_info(segment) for segment in segment_paths(path) or [path]]
    counts = [info.messages for info in infos]
    return RecordingInfo(complete=all(info.complete for info in infos),
                         messages=None if None in counts else sum(counts),
                         identity=infos[0].identity or recording_identity(path), segments=len(infos))


def _segment_info(path: Path) -> RecordingInfo:
    """:func:`recording_info` of one segment."""
    try:
        with open(path, "rb") as stream:
            head = stream.read(len(MAGIC))
            size = stream.seek(0, 2)
            stream.seek(max(size - len(MAGIC), 0))
            tail = stream.read(len(MAGIC))
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read it: {exc}") from exc
    if head != MAGIC:
        raise ReplayError(f"{path}: not an MCAP file (it does not start with MCAP's magic bytes)")
    if size < 2 * len(MAGIC) or tail != MAGIC:
        return RecordingInfo(complete=False, messages=None)
    try:
        with open(path, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            identity = next((m.metadata for m in reader.iter_metadata() if m.name == SCAN_METADATA), {})
    except Exception as exc:  # the mcap reader raises many types on a damaged summary
        raise ReplayError(f"{path}: its summary is damaged: {type(exc).__name__}: {exc}") from exc
    if summary is None or summary.statistics is None:
        return RecordingInfo(complete=True, messages=None, identity=dict(identity))
    raw = {cid for cid, channel in summary.channels.items() if channel.message_encoding == ENCODING}
    counts = summary.statistics.channel_message_counts
    return RecordingInfo(complete=True, messages=sum(counts.get(cid, 0) for cid in raw), identity=dict(identity))


def _messages(path: Path) -> Iterator[RecordedMessage]:
    """:func:`recorded_messages`, a damaged file's error as a :class:`ReplayError` naming how far it got."""
    messages = recorded_messages(path)
    count = 0
    while True:
        try:
            message = next(messages)
        except StopIteration:
            return
        except Exception as exc:  # the mcap reader and its decompressors raise many types on a damaged file
            raise ReplayError(f"{path}: unreadable after {count} messages: {type(exc).__name__}: {exc}") from exc
        count += 1
        yield message


def replay(session: zenoh.Session, path: Path, *, speed: float = 1.0,
           on_message: Callable[[int, RecordedMessage], None] | None = None,
           clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> int:
    """Publish every raw message of recording ``path`` on ``session``, on its recorded key, at the
    recorded pace sped up ``speed`` times (> 0; ``math.inf``: as fast as the network takes them).

    ``on_message(done, message)`` is called after each put (``done`` counts from 1). Returns how
    many messages were published. Raises :class:`ReplayError` for a file that is no MCAP, that holds
    no recompose messages, or that is damaged (after publishing what came before the damage).
    """
    if not (isinstance(speed, (int, float)) and speed > 0) or math.isnan(speed):
        raise ValueError(f"speed: expected a number > 0, got {speed!r}")
    path = Path(path)
    recording_info(path)  # refuses what is no MCAP file before anything is published
    publishers: dict[str, zenoh.Publisher] = {}
    start_s, first_ns, done = clock(), None, 0
    try:
        for message in _messages(path):
            if not message.topic.startswith(keys.ROOT + "/"):
                raise ReplayError(f"{path}: channel {message.topic!r} is no recompose key ({keys.ROOT}/...)")
            if first_ns is None:
                first_ns = message.log_time_ns
            wait_s = start_s + (message.log_time_ns - first_ns) / 1e9 / speed - clock()
            if wait_s > 0:
                sleep(wait_s)
            if message.topic not in publishers:
                publishers[message.topic] = session.declare_publisher(
                    message.topic, congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE)
            publishers[message.topic].put(message.payload)
            done += 1
            if on_message is not None:
                on_message(done, message)
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
    if done == 0:
        raise ReplayError(f"{path}: holds no recompose messages (no msgpack channel, or cut short before its "
                          "first chunk)")
    return done
