"""Where a run's messages go: ``run.mcap`` and the live Foxglove stream, through Foxglove's SDK.

One :class:`FoxgloveSinks` holds a ``foxglove.Context`` with up to two sinks: the SDK's MCAP
writer (zstd chunks) and its WebSocket server (protocol ``foxglove.sdk.v1``, the one the
Foxglove app opens with "Open connection").  A message logged on a channel of the context goes
to both, encoded once: the project's flat records as JSON with their JSON Schemas
(:func:`twin.logs.schemas.record_schema`), the scene and the events as Foxglove's own
well-known ``foxglove.SceneUpdate`` and ``foxglove.Log`` (protobuf, with the descriptors the SDK
ships, so the file and the stream carry Foxglove's published schemas, not copies of them).  The
channels are declared before the server starts: the SDK writes a channel into the file with its
first message, so a file holds no empty channel, and a client sees every channel from its first
connection.  (A channel the SDK 0.30 advertises while a client is connected can refuse that
client's immediate subscription -- "Unknown channel ID", seen in 2 of 3 lockstep runs whose
client connected before the first frame -- so none is created later.)

Why the SDK writes the file too (``benchmarks/log_encoding.py``): the lockstep log's frame --
four records and a scene 30 times a second -- costs 5.9e5 instructions through the SDK against
7.9e5 through the ``mcap`` package's Python writer with the JSON scene and hand-written schemas
of the previous version (-25 %, callgrind, independent of the machine's load; CPU time 109
against 128 us per frame, -15 %, measured beside it on a 2-core machine at load 15-19).

What the SDK changes in the file: its sequence numbers count the messages written to each
channel from 1, so a message the log's queue dropped leaves no jump in them; the drops are in
the ``log_stats`` metadata record (:mod:`twin.logs.writer`), which :func:`twin.logs.reader.read_log`
reports as the topic's missing messages.

The live server listens on loopback only (:func:`twin.logs.endpoint.parse_endpoint`): the Foxglove protocol has no
authentication, and a rig's data must not leave the machine unasked.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from typing import Any, BinaryIO

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from model_builder.errors import TwinError
from twin.logs.endpoint import Endpoint

SERVER_NAME = "fourbar twin"
_SDK_LOGGER = "foxglove"


class LiveStreamError(TwinError):
    """The live Foxglove server could not start (its port taken, an address refused)."""


class _FirstSdkWarning(logging.Handler):
    """Keeps the SDK's first warning since it was last read (the SDK reports the cause of a
    failed write there -- a full disk -- and then refuses every later write with a generic
    error), and keeps the SDK's own lines, one per refused message, off the user's terminal."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.first = ""

    def emit(self, record: logging.LogRecord) -> None:
        if not self.first:
            self.first = record.getMessage()

    def take(self) -> str:
        first, self.first = self.first, ""
        return first


_SDK_WARNINGS = _FirstSdkWarning()
_sdk_logger = logging.getLogger(_SDK_LOGGER)
_sdk_logger.addHandler(_SDK_WARNINGS)
_sdk_logger.propagate = False


def sdk_error(exc: BaseException) -> str:
    """What went wrong in the SDK: its exception and the first warning it logged before."""
    cause = _SDK_WARNINGS.take()
    return f"{type(exc).__name__}: {exc}" + (f"; first: {cause}" if cause else "")


@dataclass(frozen=True)
class ChannelSpec:
    """A topic as the SDK declares it: its schema (name, encoding, bytes) and message encoding."""

    topic: str
    schema: foxglove.Schema
    message_encoding: str


class FoxgloveSinks:
    """A Foxglove context writing an MCAP file and/or serving the live stream.

    Parameters
    ----------
    target : path, binary stream or None
        The MCAP file (created, or overwritten), a seekable binary stream (left open), or None
        for no file.
    channels : sequence of ChannelSpec
        Every topic that may be written (the live stream advertises them all); channel ``i`` of
        :meth:`write` is ``channels[i]``.
    chunk_size_bytes : int
        Uncompressed size at which the writer closes a chunk by itself.
    profile : str
        The MCAP header's profile.
    live : Endpoint, optional
        Serve the stream there (the port must be free: :func:`claim`).

    Raises
    ------
    LiveStreamError
        The server could not start.
    OSError, RuntimeError
        The file cannot be created.
    """

    def __init__(self, target: str | PathLike[str] | BinaryIO | None,
                 channels: Sequence[ChannelSpec], *, chunk_size_bytes: int, profile: str,
                 live: Endpoint | None = None) -> None:
        self.context = foxglove.Context()
        self._file = None
        if target is not None:
            options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile=profile,
                                       chunk_size=chunk_size_bytes, compression_threads=0)
            self._file = foxglove.open_mcap(target if hasattr(target, "write") else str(target),
                                            allow_overwrite=True, context=self.context,
                                            writer_options=options)
        self._channels = [foxglove.Channel(c.topic, schema=c.schema,
                                           message_encoding=c.message_encoding,
                                           context=self.context) for c in channels]
        self.server = None
        self.live: Endpoint | None = None
        if live is not None:
            try:
                self.server = foxglove.start_server(name=SERVER_NAME, host=live.host,
                                                    port=live.port, context=self.context)
            except Exception as exc:
                self.close()
                raise LiveStreamError(f"the Foxglove server did not start on "
                                      f"{live.host}:{live.port}: {exc}") from exc
            self.live = Endpoint(live.host, self.server.port)

    def write(self, channel: int, data: bytes, log_time_ns: int) -> None:
        """One encoded message to every sink."""
        self._channels[channel].log(data, log_time=log_time_ns)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record in the file (the live stream has none)."""
        if self._file is not None:
            self._file.write_metadata(name, dict(data))

    def flush(self) -> None:
        """Close the chunk in progress and hand the file's bytes to the OS."""
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        """Finish the file (its summary and footer) and stop the server (idempotent)."""
        try:
            if self._file is not None:
                file, self._file = self._file, None
                file.close()
        finally:
            if self.server is not None:
                server, self.server = self.server, None
                server.stop()


def json_channel(topic: str, schema_name: str, schema: Mapping[str, Any]) -> ChannelSpec:
    """A channel of JSON messages described by a JSON Schema."""
    return ChannelSpec(topic, foxglove.Schema(name=schema_name, encoding="jsonschema",
                                              data=json.dumps(schema).encode()), "json")


def well_known_channel(topic: str, message_type: type) -> ChannelSpec:
    """A channel of one of Foxglove's well-known messages (``foxglove.messages.SceneUpdate``,
    ``Log``, ...), protobuf-encoded with the SDK's published schema."""
    return ChannelSpec(topic, message_type.get_schema(), "protobuf")
