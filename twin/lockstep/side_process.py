"""A helper process fed through a pipe that the real-time loop never waits on.

Threads in the loop's own process (a log writer, a drawing thread) take the interpreter's lock
from it: measured on the lockstep run, a writer thread's bursts raised the p99 of the per-frame
compute by 15 %, a meshcat drawing thread by 100 %.  A :class:`SideProcess` does that work in a
process of its own: the loop pickles a message (~8 µs for a lockstep frame) and writes it to a
non-blocking pipe; what the pipe cannot take at once waits in a byte backlog that every later
send tries to flush, so the loop never blocks.  Messages marked droppable (a view's frames) are
dropped while the pipe is full; any message is dropped past ``backlog_cap_bytes``; both are
counted.

On a machine with few cores the child competes with the loop (and, on the bench, with the rig
emulator) for a core: each wake-up of the child costs the loop a preemption.  So the child runs
at a lower priority (:data:`CHILD_NICENESS`), and a sender may collect ``batch_s`` of messages
before writing them, which wakes the child once per batch instead of once per frame; a parent
killed by SIGKILL loses at most that batch.

The child reads the messages in order and hands them to its ``target(messages, *args)``, an
iterator that ends when the parent closes the pipe.  The child is *ready* when its target first
asks the iterator for a message (its imports and set-up done): :meth:`SideProcess.wait_ready`
lets the parent start its paced work only then, so that a child's start-up (a second or more of
CPU on a small machine) does not compete with the loop's first seconds -- on :meth:`SideProcess.close`, or when the
parent dies, even by SIGKILL: the child then finishes its work (a log closes its file whole).
The child ignores SIGINT (Ctrl-C in a terminal reaches the whole process group; the parent
decides when the child stops) and is started with ``spawn``, so it inherits no threads.
"""

from __future__ import annotations

import fcntl
import multiprocessing
import os
import pickle
import signal
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

from model_builder.errors import TwinError

PIPE_BYTES = 1 << 20
"""Pipe capacity asked of the kernel (Linux caps it at /proc/sys/fs/pipe-max-size, 1 MiB by
default): ~800 lockstep frames, 1.6 s of a run."""
BACKLOG_CAP_BYTES = 64 << 20
READY_TIMEOUT_S = 120.0
"""How long a child may take to start (imports, and compiling on a cold cache)."""
READY_POLL_S = 0.05
CHILD_NICENESS = 10
"""Added to the child's nice value: the scheduler prefers the loop when both are ready."""
_HEAD = struct.Struct("<I")
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)


class SideProcessError(TwinError):
    """The side process is gone (it failed or was killed); what it had not read is lost."""


class SideProcess:
    """A child process running ``target(messages, *args)`` on what :meth:`send` hands it.

    Parameters
    ----------
    target : callable
        ``target(messages, *args)``: a module-level function (it is pickled by name) whose first
        argument iterates over the sent objects, in order, until the parent closes the pipe.
    *args
        Picklable arguments of ``target``.
    name : str
        The process's name.
    backlog_cap_bytes : int
        Bytes that may wait in the parent beyond the pipe before new messages are dropped.
    batch_s : float
        Messages are written to the pipe at most every ``batch_s`` seconds (0: each at once);
        :meth:`close` writes the rest.

    Attributes
    ----------
    dropped : int
        Messages dropped (droppable ones while a backlog waited, any beyond the cap).
    failure : str
        Why the child stopped taking messages, for a loop that goes on without it
        (:meth:`expect_ready`, :meth:`post`, :meth:`close`); "" while it works.
    """

    def __init__(self, target: Callable[..., None], *args: Any, name: str,
                 backlog_cap_bytes: int = BACKLOG_CAP_BYTES, batch_s: float = 0.0) -> None:
        context = multiprocessing.get_context("spawn")
        reader, writer = context.Pipe(duplex=False)
        self.name = name
        self._ready = context.Event()
        self._process = context.Process(target=_child_main,
                                        args=(reader, self._ready, target, args),
                                        name=name, daemon=True)
        self._process.start()
        reader.close()
        self._writer = writer
        self._fd = writer.fileno()
        os.set_blocking(self._fd, False)
        try:
            fcntl.fcntl(self._fd, _F_SETPIPE_SZ, PIPE_BYTES)
        except OSError:      # a smaller pipe only means an earlier backlog
            pass
        self._backlog = bytearray()
        self._cap = int(backlog_cap_bytes)
        self._batch_s = float(batch_s)
        self._last_write_s = -float("inf")
        self._full = False                   # the last write left bytes behind
        self._closed = False
        self.dropped = 0
        self.failure = ""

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
        """Hand ``obj`` to the child; never blocks.

        Raises
        ------
        SideProcessError
            If the child is gone or the process was closed.
        """
        if self._closed:
            raise SideProcessError(f"{self.name}: closed")
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        now_s = time.monotonic()
        if self._full:
            self._flush(now_s)
        if self._full and (droppable or len(self._backlog) > self._cap):
            self.dropped += 1
            return
        self._backlog += _HEAD.pack(len(data))
        self._backlog += data
        if now_s - self._last_write_s >= self._batch_s:
            self._flush(now_s)

    def _write(self, data) -> int:
        try:
            return os.write(self._fd, data)
        except BlockingIOError:
            return 0
        except (BrokenPipeError, OSError) as exc:
            raise SideProcessError(f"{self.name} is gone (exit status "
                                   f"{self._process.exitcode}): {exc}") from None

    def _flush(self, now_s: float) -> None:
        written = self._write(self._backlog)
        del self._backlog[:written]
        self._full = bool(self._backlog)
        self._last_write_s = now_s

    def close(self, timeout_s: float = 10.0) -> int | None:
        """Hand over the backlog, close the pipe and wait for the child to finish (killed after
        ``timeout_s``); its exit status."""
        if self._closed:
            return self._process.exitcode
        self._closed = True
        try:
            if self._backlog and self._process.is_alive():
                os.set_blocking(self._fd, True)
                try:
                    os.write(self._fd, self._backlog)
                except OSError:
                    pass
        finally:
            self._writer.close()
            self._process.join(timeout_s)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
        status = self._process.exitcode
        if status and not self.failure:
            self.failure = f"{self.name} ended with status {status}"
        return status

    def __enter__(self) -> SideProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _child_main(reader, ready, target: Callable[..., None], args: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(CHILD_NICENESS)
    target(_messages(reader.fileno(), ready), *args)


def _messages(fd: int, ready) -> Iterator[Any]:
    """The objects on the pipe, in order, until the parent closes it (a torn last message, the
    parent killed mid-write, is left out); ``ready`` is set when the first is asked for."""
    ready.set()
    buffer = bytearray()
    while True:
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            return
        buffer += chunk
        start = 0
        while len(buffer) - start >= _HEAD.size:
            (n,) = _HEAD.unpack_from(buffer, start)
            end = start + _HEAD.size + n
            if len(buffer) < end:
                break
            yield pickle.loads(buffer[start + _HEAD.size:end])
            start = end
        del buffer[:start]
