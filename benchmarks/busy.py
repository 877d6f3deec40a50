"""Busy processes beside a command: the loaded machine of a lab PC, made on purpose.

``python benchmarks/busy.py N -- COMMAND ...`` starts N processes that each spin one core's worth
of pure CPU work at nice 0 (a calibration, a browser tab, a second run beside the rig), runs
COMMAND, and stops the busy processes whatever way COMMAND ends: its exit, an error, Ctrl-C
(which reaches COMMAND from the terminal) or SIGTERM of this script (passed on to COMMAND).  The exit status is COMMAND's (128 + N
for a command ended by signal N, as a shell gives it).  Each busy process also watches its
parent and exits when the parent is gone, so even a SIGKILL of this script leaves no spinner
behind for longer than a second.

``make test-loaded`` is ``busy.py 2 -- pytest``: the fast suite with two busy processes beside it.
In Python, :func:`busy` is the same as a context manager, for benchmarks that measure under load.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

PARENT_POLL_S = 0.5
"""How often a busy process checks that its parent is still there (s)."""


def _spin(parent_pid: int) -> None:
    """One busy process: integer arithmetic until the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the parent decides when it stops
    x = 0
    check_at = time.monotonic() + PARENT_POLL_S
    while True:
        for _ in range(100_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF
        if time.monotonic() >= check_at:
            if os.getppid() != parent_pid:
                return
            check_at += PARENT_POLL_S


@contextlib.contextmanager
def busy(n_processes: int) -> Iterator[list[int]]:
    """``n_processes`` busy processes for the block (their pids); stopped on every exit path."""
    context = multiprocessing.get_context("spawn")
    procs = [context.Process(target=_spin, args=(os.getpid(),), name=f"busy-{k}", daemon=True)
             for k in range(n_processes)]
    try:
        for proc in procs:
            proc.start()
        yield [proc.pid for proc in procs]
    finally:
        for proc in procs:
            if proc.pid is not None and proc.is_alive():
                proc.terminate()
        for proc in procs:
            if proc.pid is not None:
                proc.join(5.0)
                if proc.is_alive():
                    proc.kill()
                    proc.join()


def run_loaded(n_processes: int, command: list[str]) -> int:
    """Run ``command`` with ``n_processes`` busy processes beside it; its exit status."""
    with busy(n_processes) as pids:
        child = subprocess.Popen(command)

        def forward(signum, frame) -> None:
            child.send_signal(signum)

        # Ctrl-C in a terminal reaches the command itself (one process group): not forwarded
        previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, forward),
                    signal.SIGINT: signal.signal(signal.SIGINT, signal.SIG_IGN)}
        print(f"busy.py: {n_processes} busy processes ({', '.join(map(str, pids))}) beside: "
              f"{' '.join(command)}", file=sys.stderr, flush=True)
        try:
            code = child.wait()
            return code if code >= 0 else 128 - code        # killed by a signal: as a shell
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            if child.poll() is None:
                child.kill()
                child.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("n", type=int, help="busy processes to start beside the command")
    parser.add_argument("command", nargs=argparse.REMAINDER,
                        help="the command to run (after --)")
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command or args.n < 0:
        parser.error("expected N >= 0 and a command after --")
    return run_loaded(args.n, command)


if __name__ == "__main__":
    sys.exit(main())
