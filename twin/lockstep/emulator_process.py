"""The built-in rig: ``twin rig-emulator`` started as a separate process on loopback.

:class:`EmulatorProcess` starts the emulator with ``--port 0``, reads the ``ready
udp://127.0.0.1:PORT`` line it prints once bound, and stops it (SIGINT, then SIGKILL after a
grace period) when the block ends -- normally, on an error, or on Ctrl-C -- so that no process
is left behind.  Its JSON summary (ticks, overruns, tick compute, frames dropped by faults) is
read from its stdout at the end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from model_builder.errors import TwinError

READY_TIMEOUT_S = 60.0
START_POLL_S = 0.05
"""How often the wait for the emulator's ready line asks whether to stop (s)."""
STOP_GRACE_S = 3.0


class EmulatorError(TwinError):
    """The emulator process did not start, or died."""


class EmulatorProcess:
    """A running ``twin rig-emulator`` (context manager).

    The rig is its profile (its base spec and its differences): the host's spec is the twin's
    model and is not handed to the emulator.

    Parameters
    ----------
    mode : str
        ``control`` or ``observe``.
    faults : sequence of str
        ``--fault`` texts.
    profile : Path, optional
        The rig profile.
    seed : int, optional
    key_file : Path, optional
    stop : callable
        Polled while the emulator starts (every :data:`START_POLL_S`): a true value (Ctrl-C)
        stops the child and raises KeyboardInterrupt instead of waiting for its ready line.

    Attributes
    ----------
    url : str
        ``udp://127.0.0.1:PORT`` once started.
    summary : dict
        The emulator's JSON summary after it stopped (empty if it printed none).
    """

    def __init__(self, *, mode: str = "control", faults=(), profile: Path | None = None,
                 seed: int | None = None, key_file: Path | None = None,
                 stop: Callable[[], bool] = lambda: False) -> None:
        self.argv = [sys.executable, "-m", "twin.cli", "rig-emulator", "--port", "0",
                     "--mode", mode, "--json"]
        for fault in faults:
            self.argv += ["--fault", fault]
        if profile is not None:
            self.argv += ["--profile", str(profile)]
        if seed is not None:
            self.argv += ["--seed", str(seed)]
        if key_file is not None:
            self.argv += ["--key-file", str(key_file)]
        self.url = ""
        self.summary: dict = {}
        self._asked_to_stop = stop
        self._proc: subprocess.Popen | None = None
        self._stderr = tempfile.TemporaryFile(mode="w+")

    def __enter__(self) -> EmulatorProcess:
        self._proc = subprocess.Popen(self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._stderr, text=True, start_new_session=True)
        try:
            ready = _readline(self._proc, READY_TIMEOUT_S, self._asked_to_stop)
        except KeyboardInterrupt:
            self.stop()
            raise
        if not ready.startswith("ready "):
            self.stop()
            raise EmulatorError(f"the rig emulator did not start ({' '.join(self.argv[3:])}): "
                                + (ready.strip() or self.stderr_tail() or "no output"))
        self.url = ready.split()[1]
        return self

    def stderr_tail(self, n_lines: int = 5) -> str:
        """The last lines the emulator wrote on stderr."""
        self._stderr.seek(0)
        return " | ".join(self._stderr.read().splitlines()[-n_lines:])

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def stop(self) -> None:
        """SIGINT, wait, SIGKILL if needed; read the summary.  Safe to call twice."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
        for line in reversed((out or "").splitlines()):
            if line.startswith("{"):
                try:
                    self.summary = json.loads(line)
                except json.JSONDecodeError:
                    pass
                break
        self._proc = None


def _readline(proc: subprocess.Popen, timeout_s: float, stop: Callable[[], bool]) -> str:
    """The next stdout line of ``proc``, or "" after ``timeout_s`` or at its exit; raises
    KeyboardInterrupt as soon as ``stop()`` is true."""
    box: list[str] = []
    reader = threading.Thread(target=lambda: box.append(proc.stdout.readline()), daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout_s
    while reader.is_alive() and time.monotonic() < deadline:
        if stop():
            raise KeyboardInterrupt
        reader.join(min(START_POLL_S, max(0.0, deadline - time.monotonic())))
    return box[0] if box else ""
