"""Recording every topic of a robot to MCAP (read back with the ``mcap`` reader, shown by Foxglove).

Payloads are stored as they travel: the msgpack wire form of :mod:`common.codec`. Each message
type gets one schema (encoding "msgpack"; its data is a JSON description of the type — its name,
version, header keys and field list with types), each key expression one channel: the *raw*
channels, which replay and :func:`recorded_messages` read. Beside them :meth:`McapRecording.write_protobuf`
writes the Foxglove channels (services.recorder.foxglove): schema encoding "protobuf" with the
message file's FileDescriptorSet as schema data, message encoding "protobuf", as MCAP's
well-known protobuf encoding specifies. Metadata and attachment records (the scan's identity, its config) go
between the chunks as soon as they are added.

Chunks are flushed to disk at least every ``flush_period_s`` by the service, so a crash loses at
most the last second; a file cut short that way has no summary but its complete chunks still
read with a non-seeking reader — :func:`recorded_messages` reads both kinds (e.g. to replay the
SceneStates of a scan through other presets) and stops at the first record the file cuts short.

A recording is one or more *segments*: a recorder restarted mid-scan leaves the file it was
writing as it is and writes the next segment, ``recording.1.mcap`` after ``recording.mcap``, then
``recording.2.mcap``… (:func:`segment_paths`; each is a whole MCAP file that Foxglove opens on its
own). Readers take the first segment (or the directory holding it) and read every segment in order.
"""

from __future__ import annotations

import dataclasses
import json
import time
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from common.codec import HEADER_KEYS, Message
from services.recorder.spool import SpooledFile

if TYPE_CHECKING:
    from google.protobuf.descriptor import Descriptor, FileDescriptor
    from google.protobuf.message import Message as ProtobufMessage

ENCODING = "msgpack"
"""Schema and message encoding of every raw channel."""
PROTOBUF = "protobuf"
"""Schema and message encoding of the Foxglove channels."""
SCAN_METADATA = "recompose"
"""Name of the metadata record of a recording's scan identity (robot, scan, version: services.recorder.service)."""
FIRST_SEGMENT = "recording.mcap"
"""The file name of a recording's first segment in a scan's output directory."""


def first_segment(recording: Path) -> Path:
    """The first segment of ``recording``: the path itself, or ``recording.mcap`` in a directory."""
    recording = Path(recording)
    return recording / FIRST_SEGMENT if recording.is_dir() else recording


def segment_path(first: Path, index: int) -> Path:
    """Segment ``index`` of the recording whose first segment is ``first`` (0: ``first`` itself;
    ``recording.mcap`` -> ``recording.<index>.mcap``)."""
    if index < 0:
        raise ValueError(f"segment index: expected >= 0, got {index}")
    return first if index == 0 else first.with_name(f"{first.stem}.{index}{first.suffix}")


def segment_paths(recording: Path) -> list[Path]:
    """The segments of ``recording`` (its first segment, or the directory holding ``recording.mcap``)
    that exist, in order: the first, then ``.1``, ``.2``… as far as they run unbroken; [] when the
    first does not exist."""
    first = first_segment(recording)
    paths: list[Path] = []
    while segment_path(first, len(paths)).is_file():
        paths.append(segment_path(first, len(paths)))
    return paths


def recording_identity(path: Path) -> dict[str, str]:
    """The ``recompose`` metadata record of one segment (robot, scan, ...), read from its first
    records only (the recorder writes it first); {} for a missing, foreign or damaged file."""
    try:
        with open(path, "rb") as stream:
            for index, record in enumerate(StreamReader(_WholeReads(stream), skip_magic=False).records):
                if isinstance(record, Metadata) and record.name == SCAN_METADATA:
                    return dict(record.metadata)
                if index > 16:  # past the header, schemas and the first chunk: none was written
                    return {}
    except (OSError, EndOfFile, McapError):
        return {}
    return {}


def schema_text(msg_type: type[Message]) -> bytes:
    """JSON description of a message type: name, version, header keys, fields with their types."""
    hints = typing.get_type_hints(msg_type)
    fields = {f.name: str(hints[f.name]).replace("typing.", "") for f in dataclasses.fields(msg_type)
              if f.name != "header"}
    return json.dumps({"type": msg_type.__name__, "version": msg_type.VERSION, "header": list(HEADER_KEYS),
                       "fields": fields}, sort_keys=True).encode()


class McapRecording:
    """An open MCAP file taking wire payloads, one channel per key expression."""

    def __init__(self, path: Path, chunk_size: int = 1 << 20):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = SpooledFile(self.path)
        """Through memory: a full disk delays the recording, it does not lose it (services.recorder.spool)."""
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="recompose")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._channel_types: dict[str, str] = {}
        """Foxglove topic -> its protobuf message type."""
        self.messages = 0
        """Raw messages written."""
        self.foxglove_messages = 0
        """Foxglove (protobuf) messages written."""
        self._unflushed = 0
        self.closed = False

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError(f"{self.path} is closed")

    def write(self, key: str, msg: Message, payload: bytes) -> int:
        """Record the wire ``payload`` of ``msg`` (already decoded, for its type and stamp) on ``key``;
        returns its log time (ns since the epoch: now), for the Foxglove messages drawn from it."""
        self._check_open()
        name = type(msg).__name__
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name, ENCODING, schema_text(type(msg)))
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(key, ENCODING, self._schemas[name])
        log_time_ns = time.time_ns()
        self._writer.add_message(self._channels[key], log_time=log_time_ns, data=bytes(payload),
                                 publish_time=int(msg.header.stamp * 1e9), sequence=msg.header.seq)
        self.messages += 1
        self._unflushed += 1
        return log_time_ns

    def write_protobuf(self, topic: str, message: ProtobufMessage, *, log_time_ns: int, publish_time_ns: int) -> None:
        """Record protobuf ``message`` (a Foxglove schema's) on ``topic``: one schema per message type
        (its full name, the FileDescriptorSet of its file), one channel per topic, of one type only."""
        self._check_open()
        name = message.DESCRIPTOR.full_name
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name, PROTOBUF, file_descriptor_set(message.DESCRIPTOR))
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic, PROTOBUF, self._schemas[name])
            self._channel_types[topic] = name
        elif self._channel_types.get(topic) != name:
            raise ValueError(f"{topic}: its channel holds {self._channel_types.get(topic) or 'raw messages'}, "
                             f"not {name}")
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, data=message.SerializeToString(),
                                 publish_time=publish_time_ns)
        self.foxglove_messages += 1
        self._unflushed += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record ``name`` of string keys and values, flushed to disk at once."""
        self._check_open()
        if not name or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise ValueError(f"metadata {name!r}: expected a name and str -> str pairs, got {data!r}")
        self._writer.add_metadata(name, dict(data))
        self._unflushed += 1
        self.flush()

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        """An attachment (a file: its ``name``, e.g. "deployment.json", and media type), flushed to disk at once."""
        self._check_open()
        if not name or not media_type:
            raise ValueError(f"attachment: expected a name and a media type, got {name!r}, {media_type!r}")
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=bytes(data))
        self._unflushed += 1
        self.flush()

    @property
    def pending_bytes(self) -> int:
        """Bytes recorded and not yet on disk (the disk refused them so far)."""
        return self._file.pending_bytes

    def flush(self) -> None:
        """Write the chunk in progress to disk, with what an earlier flush could not write; OSError
        when the disk refuses it (it stays in memory for the next flush)."""
        if self._unflushed and not self.closed:
            self._writer.flush()
            self._unflushed = 0
        if not self._file.closed:
            self._file.flush()

    def close(self) -> None:
        """Write the summary and footer and close the file; OSError when the disk refuses the rest
        (the recording is finished in memory: close again to write it)."""
        if not self.closed:
            self._writer.finish()
            self.closed = True
        self._file.close()


@dataclass(frozen=True)
class RecordedMessage:
    """One message of a recording."""

    topic: str
    """The key expression it was published on."""
    type_name: str
    """Its message type (the schema name)."""
    payload: bytes
    """The wire payload (decode with :func:`common.codec.decode`)."""
    log_time_ns: int
    """When the recorder received it, ns since the epoch."""


def file_descriptor_set(descriptor: Descriptor) -> bytes:
    """The serialized FileDescriptorSet of a protobuf message ``descriptor``'s file and every file it
    imports, dependencies first: what a reader needs to decode the message with no .proto at hand.
    (protobuf is imported here, not above: reading and replaying a recording need none.)"""
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    files = FileDescriptorSet()
    seen: set[str] = set()

    def add(file: FileDescriptor) -> None:
        if file.name in seen:
            return
        seen.add(file.name)
        for dependency in file.dependencies:
            add(dependency)
        file.CopyToProto(files.file.add())

    add(descriptor.file)
    return files.SerializeToString()


class _WholeReads:
    """A binary stream whose short read is the end of the file: a record cut short by a crash ends
    the reading (as :class:`EndOfFile`) instead of being parsed from the bytes that are there."""

    def __init__(self, stream: IO[bytes]):
        self._stream = stream

    def read(self, size: int = -1) -> bytes:
        data = self._stream.read(size)
        if size > 0 and len(data) < size:
            raise EndOfFile()
        return data


def recorded_messages(recording: Path) -> Iterator[RecordedMessage]:
    """Every raw (msgpack) message of a recording — its first segment, or the directory holding it —
    segment after segment (:func:`segment_paths`), each in file order, also from a segment cut short
    by a crash (every message of its complete chunks); the Foxglove channels are left out."""
    first = first_segment(recording)
    if not first.is_file():
        raise FileNotFoundError(f"{first}: no such recording")
    for path in segment_paths(first):
        yield from _segment_messages(path)


def _segment_messages(path: Path) -> Iterator[RecordedMessage]:
    with open(path, "rb") as stream:
        reader = NonSeekingReader(_WholeReads(stream))
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.message_encoding != ENCODING:
                    continue
                yield RecordedMessage(topic=channel.topic, type_name=schema.name if schema else "",
                                      payload=message.data, log_time_ns=message.log_time)
        except EndOfFile:
            return
