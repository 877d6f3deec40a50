"""The run's MCAP log (and its live stream): a bounded queue in front of a writer thread.

The 2 ms control tick only enqueues (:meth:`McapLog.write`, a few microseconds under a lock); a
thread encodes the messages (JSON records, Foxglove's protobuf scene and log messages), hands
them to Foxglove's SDK, which adds them to zstd-compressed MCAP chunks and/or streams them live
(:mod:`twin.logs.sinks`), and flushes the file on a timer, so a chunk flush (milliseconds) never
lands in the tick.  A message may also be handed
over unbuilt, as a function of immutable data that the writer thread calls: then building its
dictionary does not land in the tick either.

Queue policy.  Every topic is declared up front with a priority class: ``measurement`` messages
are never dropped by the policy, ``scene`` messages may be.  When ``queue_capacity`` messages are
waiting, the oldest queued scene messages are dropped first, and a new scene message finding only
measurements queued is dropped itself.  Measurements are still accepted beyond the capacity (the
disk may catch up) up to ``measurement_cap``; past that hard cap the disk has not kept up for
tens of seconds, and new measurements are refused: counted per topic in :attr:`McapLog.dropped`
and totalled in the ``log_stats`` metadata record written at the end (the file's sequence
numbers are the SDK's, counting what was written).  The loop keeps its real time either way.  If
writing fails (a full disk), the file keeps what was flushed, and every later
:meth:`~McapLog.write` raises :class:`LogError` naming the cause.

Crash safety.  The writer wakes every ``flush_interval_s`` (default 50 ms), writes what is
queued, closes the chunk in progress and flushes the file to the OS, so a process killed with
SIGKILL keeps everything queued before its last wake-up, whatever the message rate (measured: 5
topics at 500 Hz + a 30 Hz scene lost 10-44 ms over 8 kills, a 20 Hz run at most its last tick;
with a 1 s timer up to 1 s was lost whatever the chunk size).  Chunks are also closed at
``chunk_size_bytes`` (uncompressed), which bounds one chunk's work when a backlog drains; the
50 ms chunks cost ~2 % of file size against 256 KiB ones.  The writer sleeps briefly after each
0.2 ms of work so the tick thread gets the GIL without waiting out the interpreter's 5 ms switch
interval.  :func:`twin.logs.reader.read_log` reads a file cut off this way.
"""

from __future__ import annotations

import atexit
import contextlib
import heapq
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from typing import Any, BinaryIO

from model_builder.errors import TwinError
from twin.logs.endpoint import Endpoint
from twin.logs.schemas import EPOCH_FLOOR_NS, encode_json
from twin.logs.sinks import ChannelSpec, FoxgloveSinks, json_channel, sdk_error, well_known_channel

MEASUREMENT = "measurement"
SCENE = "scene"
STATS_METADATA = "log_stats"
PROFILE = "fourbar-twin"
# Seconds of writing after which the writer thread sleeps briefly so the tick can take the GIL.
_BURST_S = 0.2e-3
_PAUSE_S = 50e-6


class LogError(TwinError):
    """The run log cannot take a message: closed, failed (e.g. a full disk), or misused."""


@dataclass(frozen=True)
class Topic:
    """A topic of the log, declared before the run.

    Attributes
    ----------
    name : str
        Topic, e.g. ``"/rig/measurement"``.
    schema_name : str
        Schema name: Foxglove's well-known one where it applies (``"foxglove.Log"``,
        ``"foxglove.SceneUpdate"``), the project's own otherwise (``"fourbar.RigMeasurement"``).
    schema : mapping or type
        JSON Schema of one message (JSON-encoded), or the ``foxglove.messages`` class of a
        well-known message (protobuf-encoded with the SDK's schema; its name must be
        ``schema_name``).
    priority : str
        ``"measurement"`` (never dropped by the queue policy) or ``"scene"`` (droppable).
    """

    name: str
    schema_name: str
    schema: Mapping[str, Any] | type
    priority: str = MEASUREMENT

    def __post_init__(self) -> None:
        if not self.name:
            raise LogError("topic name: expected a non-empty string, got ''")
        if self.priority not in (MEASUREMENT, SCENE):
            raise LogError(f"topic {self.name!r}: priority expected 'measurement' or 'scene', "
                           f"got {self.priority!r}")
        if not isinstance(self.schema, Mapping):
            get_schema = getattr(self.schema, "get_schema", None)
            if get_schema is None or get_schema().name != self.schema_name:
                raise LogError(f"topic {self.name!r}: expected a JSON Schema or the Foxglove "
                               f"message class of {self.schema_name!r}, got {self.schema!r}")

    @property
    def channel(self) -> ChannelSpec:
        """The topic as the SDK declares it."""
        if isinstance(self.schema, Mapping):
            return json_channel(self.name, self.schema_name, self.schema)
        return well_known_channel(self.name, self.schema)


@dataclass(frozen=True)
class LogStats:
    """Per-topic counts of a log so far (messages)."""

    enqueued: Mapping[str, int]
    written: Mapping[str, int]
    dropped: Mapping[str, int]
    high_water: int
    failure: str


class _Channel:
    """Mutable per-topic counters, guarded by the log's lock."""

    __slots__ = ("name", "channel_id", "scene", "json", "next_seq", "dropped", "written")

    def __init__(self, name: str, channel_id: int, scene: bool, json: bool) -> None:
        self.name, self.channel_id, self.scene, self.json = name, channel_id, scene, json
        self.next_seq = self.dropped = self.written = 0


class McapLog:
    """An MCAP file (and/or the live stream) written by its own thread from a bounded queue.

    Parameters
    ----------
    target : str, path, binary stream or None
        File to create, or a writable binary stream with ``write``, ``seek``, ``flush`` (left
        open), or None for the live stream alone.
    topics : sequence of Topic
        Every topic the run will write.
    queue_capacity : int
        Messages waiting beyond which scene messages are dropped (oldest first).
    measurement_cap : int
        Messages waiting beyond which measurements are refused too (hard cap, counted).
    flush_interval_s : float
        Period (s) of the writer's wake-up and flush (the chunk in progress is closed and
        written): about what a SIGKILL loses.
    chunk_size_bytes : int
        Uncompressed size at which a chunk is closed before the timer.
    live : Endpoint, optional
        Also stream every message live to Foxglove there (:mod:`twin.logs.sinks`).

    Raises
    ------
    LogError
        Bad topics or limits, or neither a file nor a live stream.
    LiveStreamError
        The live server did not start.
    OSError, RuntimeError
        The file cannot be created.
    """

    def __init__(self, target: str | PathLike[str] | BinaryIO | None, topics: Sequence[Topic],
                 *, queue_capacity: int = 4096, measurement_cap: int = 65536,
                 flush_interval_s: float = 0.05, chunk_size_bytes: int = 256 * 1024,
                 max_backlog: int | None = None, live: Endpoint | None = None) -> None:
        names = [t.name for t in topics]
        if not names or len(set(names)) != len(names):
            raise LogError(f"topics: expected distinct topic names, got {names}")
        if not 1 <= queue_capacity <= measurement_cap:
            raise LogError(f"queue limits: expected 1 <= queue_capacity <= measurement_cap, "
                           f"got {queue_capacity}, {measurement_cap}")
        if not 0.0 < flush_interval_s <= 1.0:
            raise LogError(f"flush_interval_s: expected (0, 1] s, got {flush_interval_s}")
        if max_backlog is not None and not 1 <= max_backlog <= queue_capacity:
            raise LogError(f"max_backlog: expected None or 1 .. queue_capacity, got {max_backlog}")
        if target is None and live is None:
            raise LogError("target: expected a file, a stream or a live endpoint, got none")
        self.queue_capacity = queue_capacity
        self.measurement_cap = measurement_cap
        self.max_backlog = max_backlog
        self.flush_interval_s = flush_interval_s
        self.chunk_size_bytes = chunk_size_bytes
        self.name = (f"live stream {live.url}" if target is None else
                     repr(target) if hasattr(target, "write") else str(target))
        self._sinks = FoxgloveSinks(target, [t.channel for t in topics],
                                    chunk_size_bytes=chunk_size_bytes, profile=PROFILE,
                                    live=live)
        self._channels = {t.name: _Channel(t.name, i, t.priority == SCENE,
                                           isinstance(t.schema, Mapping))
                          for i, t in enumerate(topics)}
        self._metadata_names: set[str] = {STATS_METADATA}
        self._lock = threading.Lock()
        self._measurements: deque[tuple] = deque()
        self._scenes: deque[tuple] = deque()
        self._order = 0
        self._high_water = 0
        self._open = True
        self._failure = ""
        self._stop = threading.Event()
        self._abort = threading.Event()
        self._drained = threading.Condition(self._lock)
        self._thread: threading.Thread | None = threading.Thread(
            target=self._run, name="mcap-log-writer", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    def write(self, topic: str, message: Any, log_time_ns: int) -> None:
        """Enqueue one message; never waits on the disk (unless ``max_backlog`` is set).

        A log made with ``max_backlog`` (for a simulation that runs faster than the disk, never
        for a real-time loop) makes the caller wait while more messages than that are queued,
        so that a killed run loses no more than about one flush interval.

        Parameters
        ----------
        topic : str
            A declared topic.
        message : mapping, Foxglove message or callable
            The message: for a JSON topic a mapping (numpy values allowed, NaN logged as null),
            for a well-known topic its ``foxglove.messages`` object; or a function of no
            arguments that returns it, called on the writer thread (it must read only data that
            no longer changes).  The log keeps a reference until it is written: do not mutate
            it afterwards.
        log_time_ns : int
            Epoch nanoseconds (see :class:`~twin.logs.schemas.RunClock`), also the publish
            time.

        Raises
        ------
        LogError
            Unknown topic, a run-relative stamp, or the log is closed or has failed.
        """
        chan = self._channels.get(topic)
        if chan is None:
            raise LogError(f"topic {topic!r} was not declared; declared: {list(self._channels)}")
        if log_time_ns < EPOCH_FLOOR_NS:
            raise LogError(f"log_time_ns: expected epoch nanoseconds, got {log_time_ns} "
                           f"(map run time with RunClock.t_ns)")
        with self._lock:
            if self.max_backlog is not None:
                while (self._open and len(self._measurements) + len(self._scenes)
                       >= self.max_backlog):
                    self._drained.wait(self.flush_interval_s)
            if not self._open:
                raise LogError(self._closed_reason())
            seq = chan.next_seq
            chan.next_seq = seq + 1
            n = len(self._measurements) + len(self._scenes)
            if n >= self.queue_capacity:
                n -= self._drop_oldest_scenes(n - self.queue_capacity + 1)
                if (chan.scene and n >= self.queue_capacity) or n >= self.measurement_cap:
                    chan.dropped += 1
                    return
            item = (self._order, chan, message, log_time_ns)
            self._order += 1
            (self._scenes if chan.scene else self._measurements).append(item)
            self._high_water = max(self._high_water, n + 1)

    def _drop_oldest_scenes(self, n_wanted: int) -> int:
        n = min(n_wanted, len(self._scenes))
        for _ in range(n):
            self._scenes.popleft()[1].dropped += 1
        return n

    def add_metadata(self, name: str,
                     data: Mapping[str, str] | Callable[[], Mapping[str, str]]) -> None:
        """Queue an MCAP metadata record (spec text, rig profile, parameters, command line...).

        ``data`` may be a function of no arguments returning the record, called on the writer
        thread when it reaches the record (after every message queued before it is written):
        a record that counts what was written.

        Raises
        ------
        LogError
            A name used before (or ``"log_stats"``, reserved), a non-string key or value, or
            the log is closed.
        """
        if not callable(data):
            _check_metadata(name, data)
            data = dict(data)
        if name in self._metadata_names:
            raise LogError(f"metadata {name!r}: name already used")
        with self._lock:
            if not self._open:
                raise LogError(self._closed_reason())
            self._metadata_names.add(name)
            self._measurements.append((self._order, None, (name, data), 0))
            self._order += 1

    def _closed_reason(self) -> str:
        return self._failure or f"log {self.name}: closed, it takes no more messages"

    @property
    def dropped(self) -> dict[str, int]:
        """Messages dropped so far, per topic."""
        with self._lock:
            return {c.name: c.dropped for c in self._channels.values()}

    @property
    def backlog(self) -> int:
        """Messages waiting for the writer."""
        return len(self._measurements) + len(self._scenes)

    def stats(self) -> LogStats:
        """Counts so far."""
        with self._lock:
            chans = list(self._channels.values())
            return LogStats({c.name: c.next_seq for c in chans},
                            {c.name: c.written for c in chans},
                            {c.name: c.dropped for c in chans}, self._high_water, self._failure)

    def _run(self) -> None:
        try:
            deadline = time.monotonic()
            while True:
                deadline += self.flush_interval_s
                stopping = self._stop.wait(max(0.0, deadline - time.monotonic()))
                self._drain()
                self._sinks.flush()
                if stopping and (not self.backlog or self._abort.is_set()):
                    break           # closing: every queued message written, however long
                deadline = max(deadline, time.monotonic())
            self._sinks.add_metadata(STATS_METADATA, self._stats_record())
            self._sinks.close()
        except Exception as exc:  # whatever the disk or the encoder raised: reported, not lost
            self._failure = (f"log {self.name}: writer failed ({sdk_error(exc)}); the file "
                             f"keeps what was flushed before")
            self._open = False
            with contextlib.suppress(Exception):   # the file refuses more; the server stops
                self._sinks.close()

    def _drain(self) -> None:
        """Write what is queued, in enqueue order, pausing between bursts, for at most one flush
        interval: a producer faster than the disk still gets its chunk closed and flushed every
        interval (the caller flushes), so a killed run loses at most that interval."""
        drain_start = time.monotonic()
        while not self._abort.is_set() and time.monotonic() - drain_start < self.flush_interval_s:
            with self._lock:
                measurements, self._measurements = self._measurements, deque()
                scenes, self._scenes = self._scenes, deque()
                self._drained.notify_all()
            if not measurements and not scenes:
                return
            if len(measurements) + len(scenes) > 2048:
                # Take a bounded batch; the rest goes back to the front of its queue.
                measurements, rest_m = _split(measurements, 2048)
                scenes, rest_s = _split(scenes, 512)
                with self._lock:
                    self._measurements.extendleft(reversed(rest_m))
                    self._scenes.extendleft(reversed(rest_s))
            burst_start = time.perf_counter()
            for _, chan, message, log_ns in heapq.merge(measurements, scenes):
                if chan is None:
                    name, data = message
                    if callable(data):
                        data = data()
                        _check_metadata(name, data)
                    self._sinks.add_metadata(name, data)
                else:
                    if callable(message):
                        message = message()
                    data = encode_json(message) if chan.json else message.encode()
                    self._sinks.write(chan.channel_id, data, int(log_ns))
                    chan.written += 1
                if time.perf_counter() - burst_start > _BURST_S:
                    time.sleep(_PAUSE_S)
                    burst_start = time.perf_counter()
                    if self._abort.is_set():
                        return

    def _stats_record(self) -> dict[str, str]:
        stats = self.stats()
        record = {"queue_capacity": str(self.queue_capacity),
                  "measurement_cap": str(self.measurement_cap),
                  "queue_high_water": str(stats.high_water),
                  "flush_interval_s": repr(self.flush_interval_s),
                  "chunk_size_bytes": str(self.chunk_size_bytes)}
        for name in self._channels:
            record[f"{name}.enqueued"] = str(stats.enqueued[name])
            record[f"{name}.written"] = str(stats.written[name])
            record[f"{name}.dropped"] = str(stats.dropped[name])
            record[f"{name}.unwritten"] = str(stats.enqueued[name] - stats.written[name]
                                              - stats.dropped[name])
        return record

    def close(self) -> None:
        """Drain the queue, write the ``log_stats`` metadata, finish the file, join the thread.

        The drain takes as long as the queue needs.  A second call does nothing.  An interrupt
        (Ctrl-C) while draining stops the drain (what is still queued is not written: counted
        per topic as ``unwritten`` in ``log_stats``) but still finishes the file and joins the
        thread.

        Raises
        ------
        LogError
            The writer failed; the file holds what was flushed before.
        """
        thread = self._thread
        if thread is None:
            return
        with self._lock:
            self._open = False
        self._stop.set()
        try:
            thread.join()
        except BaseException:
            self._abort.set()
            thread.join()
            raise
        finally:
            self._thread = None
            atexit.unregister(self.close)
        if self._failure:
            raise LogError(self._failure)

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: object) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except LogError as err:
            exc.add_note(str(err))


def _check_metadata(name: str, data: Mapping[str, str]) -> None:
    bad = [(k, v) for k, v in data.items() if not (isinstance(k, str) and isinstance(v, str))]
    if bad:
        raise LogError(f"metadata {name!r}: expected str keys and values, got {bad[:3]}")


def _split(queue: deque, n: int) -> tuple[deque, deque]:
    """The first ``n`` items of ``queue`` and the rest."""
    head = deque()
    while queue and len(head) < n:
        head.append(queue.popleft())
    return head, queue
