"""Messages of a run log decoded to plain Python: JSON records, and Foxglove's protobuf messages.

A log written by this version carries the scene and the events as Foxglove's well-known
protobuf messages (``foxglove.SceneUpdate``, ``foxglove.Log``) with their descriptors in the
file's schema records; older logs carry them as JSON.  Both decode to the same dictionaries: the
JSON form of Foxglove's schemas, with every field present (protobuf's defaults filled in),
timestamps and durations as ``{"sec": ..., "nsec": ...}`` and enumerations as their numbers.  So
readers (``twin replay``, ``twin calibrate``) see one shape whatever wrote the file.

A protobuf message is parsed with the descriptor its own file holds, and refused
(:class:`MessageDecodeError`) if it does not parse or carries fields that descriptor does not
know.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import DecodeError, Message
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.decoder import DecoderFactory
from mcap.records import Schema
from mcap.well_known import MessageEncoding, SchemaEncoding

from model_builder.errors import TwinError

_TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


class MessageDecodeError(TwinError):
    """A message does not decode with the schema its file declares for it."""


def protobuf_class(schema_name: str, file_descriptor_set: bytes) -> type[Message]:
    """The message class of ``schema_name`` in a serialized ``FileDescriptorSet`` (files in
    dependency order, as MCAP's protobuf profile writes them)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def plain(message: Message) -> dict[str, Any]:
    """A protobuf message as the JSON form of its schema: every field, nested as dictionaries
    and lists, times as ``{"sec", "nsec"}``, enumerations as numbers."""
    return {f.name: _field_value(f, getattr(message, f.name))
            for f in message.DESCRIPTOR.fields}


def _field_value(field: FieldDescriptor, value: Any) -> Any:
    if field.is_repeated:
        return [_single(field, v) for v in value]
    return _single(field, value)


def _single(field: FieldDescriptor, value: Any) -> Any:
    if field.type != FieldDescriptor.TYPE_MESSAGE:
        return value
    descriptor: Descriptor = field.message_type
    if descriptor.full_name in _TIME_TYPES:
        return {"sec": value.seconds, "nsec": value.nanos}
    return plain(value)


def decoder(schema: Schema | None, message_encoding: str) -> Callable[[bytes], Any]:
    """A function of a message's bytes that returns it decoded (raw bytes for an encoding this
    project does not write).

    Raises
    ------
    MessageDecodeError
        (From the returned function) the bytes do not decode with the schema.
    """
    if message_encoding == MessageEncoding.JSON:
        return json.loads
    if (message_encoding == MessageEncoding.Protobuf and schema is not None
            and schema.encoding == SchemaEncoding.Protobuf):
        cls = protobuf_class(schema.name, schema.data)

        def decode(data: bytes) -> dict[str, Any]:
            try:
                message = cls.FromString(data)
            except DecodeError as exc:
                raise MessageDecodeError(f"a {schema.name} message does not parse: {exc}"
                                         ) from exc
            if len(UnknownFieldSet(message)):
                raise MessageDecodeError(f"a {schema.name} message has fields its schema does "
                                         f"not declare")
            return plain(message)
        return decode
    return bytes


class PlainDecoderFactory(DecoderFactory):
    """For ``mcap.reader.make_reader(decoder_factories=[...])``: JSON and protobuf messages as
    :func:`decoder` gives them."""

    def decoder_for(self, message_encoding: str, schema: Schema | None):
        if message_encoding not in (MessageEncoding.JSON, MessageEncoding.Protobuf):
            return None
        return decoder(schema, message_encoding)
