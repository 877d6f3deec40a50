"""A helper process fed by the real-time loop, which never waits on it.

Threads in the loop's own process (a log writer, a drawing thread) take the interpreter's lock
from it: measured on the lockstep run, a writer thread's bursts raised the p99 of the per-frame
compute by 15 %, a meshcat drawing thread by 100 %.  A :class:`SideProcess` does that work in a
process of its own, fed one of two ways:

* **a pipe** (the live view): the loop pickles a message and writes it to a non-blocking pipe;
  what the pipe cannot take at once waits in a byte backlog that every later send tries to
  flush.  Messages marked droppable (a view's frames) are dropped while the pipe is full; any
  message is dropped past ``backlog_cap_bytes``; both are counted.  What waits in the loop's
  process dies with it.
* **a spool** (the log, :mod:`twin.lockstep.spool`): the loop appends the messages to files the
  child follows.  Nothing is dropped and nothing waits in the loop beyond its batch: a record is
  the kernel's once written, so a loop killed even by SIGKILL loses at most its last batch,
  however far behind the child is; the child then reads to the end and finishes its work.

On a machine with few cores the child competes with the loop (and, on the bench, with the rig
emulator) for a core: each wake-up of the child costs the loop a preemption.  So the child runs
at a lower priority (``niceness``, default :data:`CHILD_NICENESS`), a sender may collect
``batch_s`` of messages before writing them, and a spool's child wakes on a timer of its own,
not on the loop's writes.

The child hands its messages, in order, to ``target(messages, *args)``, an iterator that ends
when the parent closes the pipe or the spool (or dies); what the target returns is handed back
(:attr:`SideProcess.result`).  The child is *ready* when its target first asks for a message
(its imports and set-up done): :meth:`SideProcess.wait_ready` lets the parent start its paced
work only then, so that a child's start-up (a second or more of CPU on a small machine) does
not compete with the loop's first seconds.  :meth:`SideProcess.close` hands over the rest and
waits for the child as long as it makes progress (the bytes it has read; a report every second
once the wait passes one), killing it only after :data:`STALL_S` without any.  The child
ignores SIGINT and SIGHUP (Ctrl-C and a closed terminal reach the whole process group; the
parent decides when the child stops) and is started with ``spawn``, so it inherits no threads.
"""

from __future__ import annotations

import fcntl
import multiprocessing
import os
import pickle
import select
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from model_builder.errors import TwinError
from twin.lockstep.spool import HEAD, SpoolWriter, follow, record

PIPE_BYTES = 1 << 20
"""Pipe capacity asked of the kernel (Linux caps it at /proc/sys/fs/pipe-max-size, 1 MiB by
default)."""
BACKLOG_CAP_BYTES = 64 << 20
READY_TIMEOUT_S = 120.0
"""How long a child may take to start (imports, and compiling on a cold cache)."""
READY_POLL_S = 0.05
CHILD_NICENESS = 10
"""Added to the child's nice value: the scheduler prefers the loop when both are ready."""
STALL_S = 30.0
"""A closing child that has read nothing for this long is killed (s)."""
WAIT_POLL_S = 0.25
REPORT_AFTER_S = 1.0
"""A close that takes longer than this reports its progress, about once a second (s)."""
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)


class SideProcessError(TwinError):
    """The side process is gone (it failed or was killed), or its spool cannot be written."""


class SideProcess:
    """A child process running ``target(messages, *args)`` on what :meth:`send` hands it.

    Parameters
    ----------
    target : callable
        ``target(messages, *args)``: a module-level function (it is pickled by name) whose first
        argument iterates over the sent objects, in order, until the parent closes the pipe or
        the spool (or dies); its return value (picklable) becomes :attr:`result`.
    *args
        Picklable arguments of ``target``.
    name : str
        The process's name.
    spool : Path, optional
        Feed the child through a spool in this (new) folder instead of a pipe.
    backlog_cap_bytes : int
        Pipe only: bytes that may wait in the parent beyond the pipe before new messages are
        dropped.
    batch_s : float
        Messages are written at most every ``batch_s`` seconds (0: each at once); :meth:`close`
        writes the rest.
    niceness : int
        Added to the child's nice value.

    Attributes
    ----------
    dropped : int
        Messages dropped (pipe: droppable ones while a backlog waited, any beyond the cap;
        spool: those the disk refused).
    failure : str
        Why the child stopped taking messages, for a loop that goes on without it
        (:meth:`expect_ready`, :meth:`post`, :meth:`close`); "" while it works.
    result : Any
        What ``target`` returned (None until the child ended, or if it failed).
    """

    def __init__(self, target: Callable[..., Any], *args: Any, name: str,
                 spool: Path | None = None, backlog_cap_bytes: int = BACKLOG_CAP_BYTES,
                 batch_s: float = 0.0, niceness: int = CHILD_NICENESS) -> None:
        context = multiprocessing.get_context("spawn")
        self.name = name
        self._spool = SpoolWriter(spool) if spool is not None else None
        reader, writer = context.Pipe(duplex=False)
        self._results, results = context.Pipe(duplex=False)
        self._ready = context.Event()
        self._read = context.RawValue("q", 0)             # bytes the child has taken
        self._process = context.Process(
            target=_child_main, name=name, daemon=True,
            args=(reader, results, self._ready, self._read,
                  None if spool is None else str(spool), niceness, target, args))
        self._process.start()
        reader.close()
        results.close()
        self._writer = writer
        self._fd = writer.fileno()
        if self._spool is None:
            os.set_blocking(self._fd, False)
            try:
                fcntl.fcntl(self._fd, _F_SETPIPE_SZ, PIPE_BYTES)
            except OSError:      # a smaller pipe only means an earlier backlog
                pass
        self._backlog = bytearray()
        self._cap = int(backlog_cap_bytes)
        self._batch_s = float(batch_s)
        self._last_write_s = -float("inf")
        self._full = False                   # the last pipe write left bytes behind
        self._closed = False
        self.sent_bytes = 0                  # handed to the pipe or the spool
        self.dropped = 0
        self.failure = ""
        self.result: Any = None

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Wait until the child's target reads its messages.

        Raises
        ------
        SideProcessError
            If the child ended first, or was not ready within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while not self._ready.wait(READY_POLL_S):
            if not self._process.is_alive():
                raise SideProcessError(f"{self.name} ended before it was ready (exit status "
                                       f"{self._process.exitcode})")
            if time.monotonic() > deadline:
                raise SideProcessError(f"{self.name} was not ready within {timeout_s:g} s")

    def expect_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """:meth:`wait_ready`, a failure recorded in ``failure`` instead of raised."""
        try:
            self.wait_ready(timeout_s)
        except SideProcessError as exc:
            self.failure = str(exc)

    def post(self, obj: Any, *, droppable: bool = False) -> None:
        """:meth:`send`, a failure recorded in ``failure`` (and later posts ignored) instead
        of raised."""
        if self.failure:
            return
        try:
            self.send(obj, droppable=droppable)
        except SideProcessError as exc:
            self.failure = str(exc)

    @property
    def backlog_bytes(self) -> int:
        """Bytes waiting in the parent (for room in the pipe, or for their batch)."""
        return len(self._backlog)

    def send(self, obj: Any, *, droppable: bool = False) -> None:
        """Hand ``obj`` to the child; never waits on it.

        Raises
        ------
        SideProcessError
            If the child is gone, the spool cannot be written, or the process was closed.
        """
        if self._closed:
            raise SideProcessError(f"{self.name}: closed")
        data = record(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
        now_s = time.monotonic()
        if self._full:
            self._flush(now_s)
        if self._full and (droppable or len(self._backlog) > self._cap):
            self.dropped += 1
            return
        self._backlog += data
        if now_s - self._last_write_s >= self._batch_s:
            self._flush(now_s)

    def _flush(self, now_s: float) -> None:
        if self._spool is not None:
            if self._process.exitcode is not None:      # nobody reads the spool any more
                raise SideProcessError(f"{self.name} ended with status "
                                       f"{self._process.exitcode} before its spool did")
            try:
                self._spool.write(self._backlog)
            except OSError as exc:
                self.dropped += _count_records(self._backlog)
                self._backlog.clear()
                raise SideProcessError(f"{self.name}: cannot write its spool in "
                                       f"{self._spool.directory} ({exc.strerror})") from None
            written = len(self._backlog)
        else:
            try:
                written = os.write(self._fd, self._backlog)
            except BlockingIOError:
                written = 0
            except OSError as exc:
                raise SideProcessError(f"{self.name} is gone (exit status "
                                       f"{self._process.exitcode}): {exc}") from None
        del self._backlog[:written]
        self.sent_bytes += written
        self._full = bool(self._backlog)
        self._last_write_s = now_s

    def close(self, progress: Callable[[float, float], None] | None = None,
              stall_s: float = STALL_S) -> int | None:
        """Hand over the rest, close the pipe or the spool and wait for the child to finish;
        its exit status.

        The wait lasts as long as the child makes progress; after ``stall_s`` without any it
        is killed.  ``progress(fraction, elapsed_s)`` is called about once a second once the
        close has taken :data:`REPORT_AFTER_S`: the share of the handed-over bytes the child
        has read, and the time since the close began.
        """
        if self._closed:
            return self._process.exitcode
        self._closed = True
        started = time.monotonic()
        reporter = _Reporter(started, progress)
        try:
            self._hand_over(reporter, stall_s)
        finally:
            self._writer.close()
            self._wait(reporter, stall_s)
        status = self._process.exitcode
        if self._results.poll():
            try:
                self.result = self._results.recv()
            except (EOFError, OSError, pickle.UnpicklingError):
                pass
        self._results.close()
        if status and not self.failure:
            self.failure = f"{self.name} ended with status {status}"
        return status

    def _hand_over(self, reporter: _Reporter, stall_s: float) -> None:
        """The backlog to the child: into the spool (then its end), or the pipe as the child
        reads it (while it is alive and makes progress)."""
        if self._spool is not None:
            try:
                if self._backlog and not self.failure:
                    self._flush(time.monotonic())
            except SideProcessError as exc:
                self.failure = str(exc)
            finally:
                try:
                    self._spool.close()
                except OSError as exc:
                    self.failure = self.failure or f"{self.name}: cannot end its spool ({exc})"
            return
        last_read, last_progress = self._read.value, time.monotonic()
        while self._backlog and self._process.is_alive():
            select.select((), (self._fd,), (), WAIT_POLL_S)
            try:
                self._flush(time.monotonic())
            except SideProcessError:
                return
            now = time.monotonic()
            if self._read.value != last_read:
                last_read, last_progress = self._read.value, now
            elif now - last_progress > stall_s:
                return
            reporter(self._fraction(), now)

    def _wait(self, reporter: _Reporter, stall_s: float) -> None:
        """Join the child while it makes progress; kill it after ``stall_s`` without any."""
        last_read, last_progress = self._read.value, time.monotonic()
        while True:
            self._process.join(WAIT_POLL_S)
            if not self._process.is_alive():
                break
            now = time.monotonic()
            if self._read.value != last_read:
                last_read, last_progress = self._read.value, now
            elif now - last_progress > stall_s:
                self.failure = (f"{self.name} made no progress for {stall_s:g} s: killed, "
                                f"{self._fraction():.0%} of what it was sent taken")
                self._process.kill()
                self._process.join()
                break
            reporter(self._fraction(), now)

    def _fraction(self) -> float:
        total = self.sent_bytes + len(self._backlog)
        return min(1.0, self._read.value / total) if total else 1.0

    def __enter__(self) -> SideProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SideWorker:
    """The loop's handle of a side process: what the log and the live view share.

    Made with the :class:`SideProcess` it drives, whose readiness it waits for (a failure to
    start is recorded, not raised: the loop goes on without the child).
    """

    def __init__(self, process: SideProcess) -> None:
        self._process = process
        process.expect_ready()

    @property
    def failure(self) -> str:
        """Why the child stopped taking messages ("" while it works); the loop goes on
        without it."""
        return self._process.failure

    @property
    def dropped(self) -> int:
        """Messages the child could not be given."""
        return self._process.dropped

    def close(self) -> None:
        """Let the child finish what it was sent, and wait for it."""
        self._process.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Reporter:
    """Calls ``progress(fraction, elapsed_s)`` about once a second after the first second."""

    def __init__(self, started: float, progress: Callable[[float, float], None] | None
                 ) -> None:
        self._started, self._progress = started, progress
        self._next = started + REPORT_AFTER_S

    def __call__(self, fraction: float, now: float) -> None:
        if self._progress is not None and now >= self._next:
            self._next = now + 1.0
            self._progress(fraction, now - self._started)


def _count_records(data: bytes | bytearray) -> int:
    """Whole records in ``data``."""
    n, start = 0, 0
    while len(data) - start >= HEAD.size:
        (size,) = HEAD.unpack_from(data, start)
        start += HEAD.size + size
        n += 1
    return n


def _child_main(reader, results, ready, read, spool: str | None, niceness: int,
                target: Callable[..., Any], args: tuple) -> None:
    for signum in (signal.SIGINT, signal.SIGHUP):
        signal.signal(signum, signal.SIG_IGN)
    os.nice(niceness)
    fd = reader.fileno()
    if spool is None:
        messages = _pipe_messages(fd, ready, read)
    else:
        messages = _spool_messages(Path(spool), fd, ready, read)
    results.send(target(messages, *args))


def _counter(read) -> Callable[[int], None]:
    def count(n: int) -> None:
        read.value += n
    return count


def _pipe_messages(fd: int, ready, read) -> Iterator[Any]:
    """The objects on the pipe, in order, until the parent closes it (a torn last message, the
    parent killed mid-write, is left out); ``ready`` is set when the first is asked for."""
    ready.set()
    count = _counter(read)
    buffer = bytearray()
    while True:
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            return
        count(len(chunk))
        buffer += chunk
        start = 0
        while len(buffer) - start >= HEAD.size:
            (n,) = HEAD.unpack_from(buffer, start)
            end = start + HEAD.size + n
            if len(buffer) < end:
                break
            yield pickle.loads(buffer[start + HEAD.size:end])
            start = end
        del buffer[:start]


def _spool_messages(directory: Path, life_fd: int, ready, read) -> Iterator[Any]:
    """The objects of the spool, in order, until its end record or, after the parent's death
    (its end of the pipe closed without an end record), to the end of what it wrote."""
    ready.set()

    def parent_alive(wait_s: float) -> bool:
        readable, _, _ = select.select((life_fd,), (), (), wait_s)
        return not (readable and os.read(life_fd, 1) == b"")

    for payload in follow(directory, parent_alive, _counter(read)):
        yield pickle.loads(payload)
