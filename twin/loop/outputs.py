"""Output folders that are never half-written, and files streamed into them.

A command that writes files works in a fresh hidden folder beside its destination
(``.NAME.partial-PID``) and, when it ends (completed, failed or interrupted), writes a
``summary.json`` whose ``status`` says how it ended, then renames the folder into place: the
destination is either absent, the previous run's complete folder, or this run's complete folder
-- never a mix of two runs.  A process killed outright (SIGKILL) leaves only the hidden partial
folder behind; the next :class:`OutputDir` for the same destination finds it
(:attr:`OutputDir.leftovers`, :func:`partial_folders`) so that the command can say where it is.

:class:`OutputDir` checks the destination before any work (a bad ``--out`` is found in
milliseconds, not after an hour of simulation), and :func:`check_output_file` a file a command
will write at its end (``--html``, ``--plot``).
"""

from __future__ import annotations

import csv
import glob
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from model_builder.errors import ArgumentError
from twin.loop.jsonio import dumps


def partial_folders(destination: Path) -> list[tuple[Path, int, bool]]:
    """The hidden partial folders of ``destination`` (``.NAME.partial-PID``), newest first:
    each with the PID that made it and whether that process is still running."""
    destination = Path(destination)
    found = []
    for path in destination.parent.glob(f".{glob.escape(destination.name)}.partial-*"):
        pid_text = path.name.rsplit("-", 1)[-1]
        if not (path.is_dir() and pid_text.isdigit()):
            continue
        found.append((path, int(pid_text), _running(int(pid_text))))
    return sorted(found, key=lambda item: item[0].stat().st_mtime, reverse=True)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def check_output_file(path: Path, argument: str) -> Path:
    """Refuse, before any work, a file that could not be written at the end of the command.

    Its folder must exist and take a new file (tried for real, as for :func:`check_output_dir`),
    and the path must not be a folder.
    """
    path = Path(path)
    folder = path.resolve().parent
    if path.is_dir():
        raise ArgumentError(argument, f"expected a file, got the folder {str(path)!r}")
    if not folder.is_dir():
        raise ArgumentError(argument, f"no folder {str(folder)!r} to write {path.name} into")
    try:
        fd, probe = tempfile.mkstemp(prefix=".twin-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ArgumentError(argument, f"cannot write {path.name} in {str(folder)!r}: "
                            f"{exc.strerror}") from None
    return path


def check_output_dir(path: Path, argument: str = "--out") -> Path:
    """Refuse, before any work, a destination that cannot become this run's output folder.

    It must not be an existing file, and a folder must be creatable in its nearest existing
    ancestor (tried for real: permission bits say nothing for root or on read-only mounts).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ArgumentError(argument, f"expected a directory, got the existing file {str(path)!r}")
    ancestor = path.resolve().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ArgumentError(argument, f"cannot create {str(path)!r}: {str(ancestor)!r} is a "
                            f"file, not a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".twin-probe-", dir=ancestor))
    except OSError as exc:
        raise ArgumentError(argument, f"cannot create {str(path)!r}: {exc.strerror} in "
                            f"{str(ancestor)!r}") from None
    return path


class OutputDir:
    """A run's output folder, written in a hidden partial folder and renamed into place.

    Parameters
    ----------
    destination : Path
        Where the finished folder goes (checked by :func:`check_output_dir` first).
    argument : str
        The option that named it, for error messages.

    Use ``out.path / name`` for files while the run goes on, then :meth:`finish` once with the
    summary (it always writes ``summary.json`` with the given ``status``).

    Attributes
    ----------
    leftovers : list of (Path, int, bool)
        Partial folders of the same destination left by other runs (:func:`partial_folders`):
        a run killed before it finished, or one still running.
    """

    def __init__(self, destination: Path, argument: str = "--out") -> None:
        self.destination = check_output_dir(Path(destination), argument).resolve()
        self.path = self.destination.parent / f".{self.destination.name}.partial-{os.getpid()}"
        self.leftovers = [p for p in partial_folders(self.destination) if p[0] != self.path]
        try:
            self.destination.parent.mkdir(parents=True, exist_ok=True)
            if self.path.exists():
                shutil.rmtree(self.path)
            self.path.mkdir()
        except OSError as exc:
            raise ArgumentError(argument, f"cannot create {str(destination)!r}: "
                                f"{exc.strerror}") from None
        self.finished = False

    def finish(self, summary: dict[str, Any]) -> Path:
        """Write ``summary.json`` (which must hold a ``status``) and rename into place."""
        if "status" not in summary:
            raise ArgumentError("summary", "expected a 'status' entry")
        (self.path / "summary.json").write_text(dumps(summary, indent=2) + "\n",
                                                encoding="utf-8")
        old = None
        if self.destination.exists():
            old = self.destination.parent / f".{self.destination.name}.old-{os.getpid()}"
            os.replace(self.destination, old)
        os.replace(self.path, self.destination)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self.finished = True
        return self.destination

    def discard(self) -> None:
        """Remove the partial folder (a run that produced nothing worth keeping)."""
        shutil.rmtree(self.path, ignore_errors=True)


class CsvStream:
    """Rows appended to a CSV file as they are made (flushed, so a crash keeps what was written)."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = Path(path)
        self._fh = self.path.open("w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(columns)
        self.n_rows = 0

    def write(self, row: Sequence[Any]) -> None:
        self._writer.writerow(row)
        self.n_rows += 1
        if self.n_rows % 500 == 0:
            self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> CsvStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_dict_rows(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    """A list of flat dicts as CSV (columns from the first row)."""
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return Path(path)
