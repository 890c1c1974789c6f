"""Recording every topic of a robot to MCAP (read back with the ``mcap`` reader).

Payloads are stored as they travel: the msgpack wire form of :mod:`common.codec`. Each message
type gets one schema (encoding "msgpack"; its data is a JSON description of the type — its name,
version, header keys and field list with types), each key expression one channel. Chunks are
flushed to disk at least every ``flush_period_s`` by the service, so a crash loses at most the
last second; a file cut short that way has no summary but its chunks still read with a
non-seeking reader — :func:`recorded_messages` reads both kinds (e.g. to replay the SceneStates
of a scan through other presets).
"""

from __future__ import annotations

import dataclasses
import json
import time
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from common.codec import HEADER_KEYS, Message

ENCODING = "msgpack"
"""Schema and message encoding of every channel."""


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
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="recompose")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        self._unflushed = 0
        self.closed = False

    def write(self, key: str, msg: Message, payload: bytes) -> None:
        """Record the wire ``payload`` of ``msg`` (already decoded, for its type and stamp) on ``key``."""
        if self.closed:
            raise RuntimeError(f"{self.path} is closed")
        name = type(msg).__name__
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name, ENCODING, schema_text(type(msg)))
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(key, ENCODING, self._schemas[name])
        self._writer.add_message(self._channels[key], log_time=time.time_ns(), data=bytes(payload),
                                 publish_time=int(msg.header.stamp * 1e9), sequence=msg.header.seq)
        self.messages += 1
        self._unflushed += 1

    def flush(self) -> None:
        """Write the chunk in progress to disk (no-op when nothing new came)."""
        if self._unflushed and not self.closed:
            self._writer.flush()
            self._unflushed = 0

    def close(self) -> None:
        """Write the summary and footer and close the file."""
        if self.closed:
            return
        self._writer.finish()
        self._file.close()
        self.closed = True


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


def recorded_messages(path: Path) -> Iterator[RecordedMessage]:
    """Every message of an MCAP recording in file order, also from a file cut short by a crash."""
    with open(path, "rb") as stream:
        reader = NonSeekingReader(stream)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                yield RecordedMessage(topic=channel.topic, type_name=schema.name if schema else "",
                                      payload=message.data, log_time_ns=message.log_time)
        except EndOfFile:
            return
