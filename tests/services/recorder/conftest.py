"""Reading a recording's Foxglove channels back as a viewer would: from the file alone."""

from __future__ import annotations

from pathlib import Path

import pytest
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader

from services.recorder.foxglove import CHANNELS


def _decode_by_schema(schema_data: bytes, type_name: str, payload: bytes):
    """``payload`` decoded with only the schema's FileDescriptorSet at hand (a fresh descriptor pool)."""
    pool = descriptor_pool.DescriptorPool()
    files = FileDescriptorSet.FromString(schema_data)
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(type_name)).FromString(payload)


def read_foxglove(path: Path) -> dict[str, list]:
    """Topic -> its messages, each parsed by the foxglove_schemas_protobuf class of its channel, after
    checking that the schema's own FileDescriptorSet decodes the same payload to the same message."""
    channels: dict[str, list] = {}
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            if channel.message_encoding != "protobuf":
                continue
            assert schema.encoding == "protobuf"
            name = channel.topic.split("/", 3)[3]
            cls = CHANNELS[name]
            assert schema.name == cls.DESCRIPTOR.full_name
            by_schema = _decode_by_schema(schema.data, schema.name, message.data)
            parsed = cls.FromString(message.data)
            assert by_schema.SerializeToString(deterministic=True) == parsed.SerializeToString(deterministic=True)
            channels.setdefault(channel.topic, []).append(parsed)
    return channels


@pytest.fixture
def foxglove_channels():
    """:func:`read_foxglove`: a recording's Foxglove channels, decoded from the file's schemas."""
    return read_foxglove
