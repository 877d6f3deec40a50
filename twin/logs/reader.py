"""Reading a run's MCAP log back, whole or cut off by a crash.

``mcap.reader.make_reader`` refuses a file without its summary (a run killed with SIGKILL), so
:func:`read_log` first walks the file's top-level records (opcode, length) to find where the last
whole record ends, then reads up to there with the mcap stream reader and decodes the messages
(JSON records; Foxglove's protobuf scene and log messages, :mod:`twin.logs.decoding`).  A cut-off
file is not an error: the result says ``truncated`` and what was read.  A file that is not MCAP,
or a whole record that does not decode, raises :class:`LogFormatError`.

The per-topic summaries (counts, rates, gaps, messages missing) cover every topic even when only
some topics' messages are kept, so a long run can be summarised without holding its messages in
memory.  Missing messages: a file written by Foxglove's SDK (this version) numbers each
channel's messages from 1 as they were written, and its ``log_stats`` metadata counts what the
log's queue dropped; an older file's sequence numbers were the log's enqueue counter from 0, so
a drop shows as a jump.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import SchemaEncoding

from model_builder.errors import TwinError
from twin.logs.decoding import MessageDecodeError, decoder
from twin.logs.writer import STATS_METADATA

_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")
_SDK_LIBRARY = "foxglove-sdk"


class LogFormatError(TwinError):
    """A file is not an MCAP log, or a whole record in it does not decode."""


@dataclass(frozen=True, slots=True)
class LoggedMessage:
    """One message as read back.

    Attributes
    ----------
    topic : str
    log_time_ns, publish_time_ns : int
        Epoch nanoseconds.
    sequence : int
        Per-topic enqueue counter (a jump means messages were dropped).
    data : Any
        The decoded JSON (raw bytes for a non-JSON channel).
    """

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: Any


@dataclass(frozen=True)
class TopicSummary:
    """What a topic holds.

    Attributes
    ----------
    topic, schema_name : str
    n_messages : int
    first_ns, last_ns : int
        Log times of the first and last message (epoch ns; 0 when empty).
    rate_hz : float
        (n - 1) / (last - first) (NaN for fewer than two messages).
    median_period_s, max_gap_s : float
        Median and largest interval between consecutive log times (s; NaN when undefined).
    n_missing : int
        Messages the log's queue dropped: as its ``log_stats`` metadata counts them (a file of
        this version), or from the jumps in the sequence numbers up to the last one read (an
        older file, whose drops after that are counted only in ``log_stats``).
    """

    topic: str
    schema_name: str
    n_messages: int
    first_ns: int
    last_ns: int
    rate_hz: float
    median_period_s: float
    max_gap_s: float
    n_missing: int


@dataclass(frozen=True)
class RunLog:
    """A log as read back.

    Attributes
    ----------
    path : str
    messages : tuple of LoggedMessage
        The kept topics' messages, in file order.
    schemas : mapping
        Topic -> (schema name, JSON Schema as a dict; empty for a protobuf schema).
    schema_records : mapping
        Topic -> the file's schema record (name, encoding, data: e.g. the protobuf
        ``FileDescriptorSet`` of a Foxglove message).
    metadata : mapping
        Metadata record name -> its key/value strings.
    summaries : mapping
        Topic -> :class:`TopicSummary`, for every topic in the file.
    truncated : bool
        The file ends before its footer (the run was cut off); ``note`` says where.
    note : str
        Empty for a complete file.
    """

    path: str
    messages: tuple[LoggedMessage, ...]
    schemas: Mapping[str, tuple[str, dict[str, Any]]]
    schema_records: Mapping[str, Schema]
    metadata: Mapping[str, Mapping[str, str]]
    summaries: Mapping[str, TopicSummary]
    truncated: bool
    note: str

    def on(self, topic: str) -> tuple[LoggedMessage, ...]:
        """The kept messages of one topic, in file order."""
        return tuple(m for m in self.messages if m.topic == topic)


def _whole_prefix(f: BinaryIO, size: int) -> tuple[int, bool]:
    """Bytes up to the end of the last whole record, and whether the file is complete.

    ``f`` is positioned after the leading magic.
    """
    pos = len(_MAGIC)
    while pos + _RECORD_HEAD.size <= size:
        f.seek(pos)
        opcode, length = _RECORD_HEAD.unpack(f.read(_RECORD_HEAD.size))
        end = pos + _RECORD_HEAD.size + length
        if end > size:
            break
        if opcode == Opcode.FOOTER:
            f.seek(end)
            if f.read(len(_MAGIC)) == _MAGIC:
                return end + len(_MAGIC), True
            return end, False
        pos = end
    return pos, False


class _Bounded:
    """A read-only view of the first ``n_bytes`` of a file."""

    def __init__(self, f: BinaryIO, n_bytes: int) -> None:
        self._f, self._left = f, n_bytes

    def read(self, n: int) -> bytes:
        data = self._f.read(min(n, self._left))
        self._left -= len(data)
        return data


def summarize_topic(topic: str, schema_name: str, log_times_ns: list[int],
                    sequences: list[int], first_sequence: int = 0,
                    dropped: int | None = None) -> TopicSummary:
    """Counts, rate and gaps of one topic from its messages' log times and sequence numbers.

    Missing messages are ``dropped`` when the log counted them, else the jumps in the sequence
    numbers, which start at ``first_sequence``.
    """
    n = len(log_times_ns)
    if n == 0:
        return TopicSummary(topic, schema_name, 0, 0, 0, *(3 * [float("nan")]), dropped or 0)
    t = np.asarray(log_times_ns, dtype=np.int64)
    dt_s = np.diff(t) / 1e9
    seq = np.asarray(sequences, dtype=np.int64)
    jumps = np.diff(seq)
    missing = (int(np.sum(jumps[jumps > 1] - 1)) + int(seq[0]) - first_sequence
               if dropped is None else dropped)
    span_s = (t[-1] - t[0]) / 1e9
    rate = (n - 1) / float(span_s) if n > 1 and span_s > 0 else float("nan")
    median = float(np.median(dt_s)) if n > 1 else float("nan")
    largest = float(np.max(dt_s)) if n > 1 else float("nan")
    return TopicSummary(topic, schema_name, n, int(t[0]), int(t[-1]), rate, median, largest,
                        missing)


def read_log(path: str | PathLike[str], topics: Collection[str] | None = None) -> RunLog:
    """Read an MCAP run log, complete or cut off.

    Parameters
    ----------
    path : str or path
        The file.
    topics : collection of str, optional
        Topics whose messages are decoded and kept (default: all; ``()`` keeps none, for a
        summary of a long run).

    Returns
    -------
    RunLog

    Raises
    ------
    LogFormatError
        Not an MCAP file, or a whole record in it is corrupt.
    OSError
        The file cannot be read.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise LogFormatError(f"{path}: not an MCAP file (no MCAP magic at the start)")
        n_whole, complete = _whole_prefix(f, size)
        f.seek(0)
        reader = StreamReader(_Bounded(f, n_whole), validate_crcs=True)
        library = ""
        schemas: dict[int, Schema] = {}
        decoders: dict[int, Callable[[bytes], Any]] = {}
        channels: dict[int, Channel] = {}
        metadata: dict[str, dict[str, str]] = {}
        kept: list[LoggedMessage] = []
        times: dict[int, list[int]] = {}
        sequences: dict[int, list[int]] = {}
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise LogFormatError(f"{path}: message on undeclared channel "
                                             f"{record.channel_id}")
                    times.setdefault(record.channel_id, []).append(record.log_time)
                    sequences.setdefault(record.channel_id, []).append(record.sequence)
                    if topics is None or channel.topic in topics:
                        decode = decoders.get(channel.id)
                        if decode is None:
                            decode = decoders[channel.id] = decoder(
                                schemas.get(channel.schema_id), channel.message_encoding)
                        kept.append(LoggedMessage(channel.topic, record.log_time,
                                                  record.publish_time, record.sequence,
                                                  decode(record.data)))
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Header):
                    library = record.library
        except EndOfFile:
            if complete:
                raise LogFormatError(f"{path}: ends inside its footer") from None
        except (McapError, MessageDecodeError, ValueError, struct.error,
                zstandard.ZstdError) as exc:
            raise LogFormatError(f"{path}: corrupt record in the first {n_whole} bytes: "
                                 f"{exc}") from exc
    topic_schemas: dict[str, tuple[str, dict[str, Any]]] = {}
    schema_records: dict[str, Schema] = {}
    summaries: dict[str, TopicSummary] = {}
    by_sdk = library.startswith(_SDK_LIBRARY)
    stats = metadata.get(STATS_METADATA, {})
    for cid, channel in channels.items():
        schema = schemas.get(channel.schema_id)
        name = schema.name if schema is not None else ""
        body = (json.loads(schema.data) if schema is not None
                and schema.encoding == SchemaEncoding.JSONSchema else {})
        topic_schemas[channel.topic] = (name, body)
        if schema is not None:
            schema_records[channel.topic] = schema
        dropped = stats.get(f"{channel.topic}.dropped")
        summaries[channel.topic] = summarize_topic(
            channel.topic, name, times.get(cid, []), sequences.get(cid, []),
            first_sequence=1 if by_sdk else 0,
            dropped=int(dropped) if by_sdk and dropped is not None else None)
    note = "" if complete else (
        f"{path}: cut off after {n_whole} of {size} bytes (the run did not finish the log); "
        f"read {sum(s.n_messages for s in summaries.values())} whole messages")
    return RunLog(str(path), tuple(kept), topic_schemas, schema_records, metadata, summaries,
                  not complete, note)
