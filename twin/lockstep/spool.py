"""A spool: records one process appends to numbered files and another follows.

What a real-time loop hands to a helper process through a pipe waits in the pipe (1 MiB) and
then in the loop's own memory until the helper reads it; a helper that a busy machine starves
for CPU (a log writer at a low priority) leaves seconds of the run there, and a SIGKILL of the
loop loses them all (measured before this module: 2.2-2.8 s of a killed ``twin run``'s log).  A
spool hands them to the kernel instead: a record is safe once the loop's ``write`` returns,
whatever then happens to the loop and however far behind its reader is, so a killed run loses
only what it had not yet written (its last batch).

Layout: ``DIR/000000.seg``, ``DIR/000001.seg``, ...; each a sequence of records, a 4-byte
little-endian length then that many bytes; a record of length 0 ends the spool (the writer
closed it).  The writer starts a new segment after :data:`SEGMENT_BYTES`, between two writes
(a record never spans two segments), and never touches a segment again once the next exists;
the reader deletes each segment it has read to the end, so the spool on disk is only as long
as the reader is behind.
"""

from __future__ import annotations

import os
import shutil
import struct
from collections.abc import Callable, Iterator
from pathlib import Path

SEGMENT_BYTES = 16 << 20
"""A new segment after this many bytes (~25 s of a lockstep run's log)."""
READ_BYTES = 1 << 16
HEAD = struct.Struct("<I")
END = HEAD.pack(0)


def segment_path(directory: Path, n: int) -> Path:
    """The ``n``-th segment file of the spool in ``directory``."""
    return directory / f"{n:06d}.seg"


def record(payload: bytes) -> bytes:
    """``payload`` framed as one record (its length, then the bytes); never empty."""
    if not payload:
        raise ValueError("a record must not be empty: a record of length 0 ends the spool")
    return HEAD.pack(len(payload)) + payload


class SpoolWriter:
    """The writing end: whole records appended to the current segment.

    Parameters
    ----------
    directory : Path
        Created here (it must not exist).

    Raises
    ------
    OSError
        The folder or the first segment cannot be created.
    """

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir()
        self._n = 0
        self._segment_bytes = 0
        self.bytes_written = 0
        self._fd = os.open(segment_path(self.directory, 0), os.O_WRONLY | os.O_CREAT | os.O_EXCL,
                           0o644)

    def write(self, data: bytes | bytearray) -> None:
        """Append ``data`` (whole records) to the spool, all of it.

        Raises
        ------
        OSError
            The disk refused (full, read-only, gone): what was written before stays readable.
        """
        if self._segment_bytes >= SEGMENT_BYTES:
            self._roll()
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._segment_bytes += n
            self.bytes_written += n

    def _roll(self) -> None:
        fd = os.open(segment_path(self.directory, self._n + 1),
                     os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        os.close(self._fd)
        self._fd, self._n, self._segment_bytes = fd, self._n + 1, 0

    def close(self) -> None:
        """Write the end record and close (idempotent)."""
        if self._fd < 0:
            return
        try:
            self.write(END)
        finally:
            os.close(self._fd)
            self._fd = -1


def follow(directory: Path, writer_alive: Callable[[float], bool],
           on_read: Callable[[int], None] = lambda n: None, poll_s: float = 0.1
           ) -> Iterator[bytes]:
    """The records of the spool in ``directory``, in order, as the writer appends them.

    Parameters
    ----------
    directory : Path
    writer_alive : callable
        ``writer_alive(wait_s)`` waits up to ``wait_s`` (it may return sooner) and says whether
        the writer may still append: False once it closed the spool or died.
    on_read : callable
        Called with the bytes read each time some are (a progress counter).
    poll_s : float
        How long to wait for more at the end of what is written (s).

    The iteration ends at the end record, or, once the writer is gone without one (killed),
    after everything it wrote (a record it was cut off in the middle of is left out).  Each
    segment read to its end is deleted, and the folder once the iteration ends.
    """
    n, buffer, alive = 0, bytearray(), True
    f = open(segment_path(directory, 0), "rb")
    try:
        while True:
            chunk = f.read(READ_BYTES)
            if chunk:
                on_read(len(chunk))
                buffer += chunk
                start = 0
                while len(buffer) - start >= HEAD.size:
                    (size,) = HEAD.unpack_from(buffer, start)
                    if size == 0:
                        return
                    end = start + HEAD.size + size
                    if len(buffer) < end:
                        break
                    yield bytes(buffer[start + HEAD.size:end])
                    start = end
                del buffer[:start]
                continue
            following = segment_path(directory, n + 1)
            if following.exists():
                rest = f.read()                  # written before the next segment was begun
                if rest:
                    f.seek(-len(rest), os.SEEK_CUR)
                    continue
                f.close()
                os.unlink(segment_path(directory, n))
                n += 1
                f = open(following, "rb")
                continue
            if not alive:
                return
            alive = writer_alive(poll_s)
    finally:
        f.close()
        shutil.rmtree(directory, ignore_errors=True)
