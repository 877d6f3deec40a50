"""Set-up of each worker process of the embedded cluster (a Dask preload module).

A Ctrl-C in a terminal reaches every process of the foreground group, the spawned workers too;
the client alone handles it (it stops submitting, keeps what finished, closes the cluster), so
the workers ignore SIGINT instead of each printing a KeyboardInterrupt traceback.

While the cluster closes, a worker's heartbeat may meet the scheduler's closed connection;
the worker logs that (and retries) with the connection error's whole traceback.  A worker
keeps the line and the error's one-line summary (:class:`QuietHeartbeat`): the traceback of a
race the user did nothing about reads as a crash.
"""

from __future__ import annotations

import logging
import signal
import threading

HEARTBEAT_FAILURE = "Failed to communicate with scheduler during heartbeat."


class QuietHeartbeat(logging.Filter):
    """Replace the traceback of a failed heartbeat by the error's one-line summary."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg == HEARTBEAT_FAILURE and record.exc_info:
            error = record.exc_info[1]
            record.msg = f"{HEARTBEAT_FAILURE} ({type(error).__name__}: {error})"
            record.exc_info, record.exc_text = None, None
        return True


def dask_setup(worker) -> None:
    """Called by Dask in the worker process when the worker starts."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("distributed.worker").addFilter(QuietHeartbeat())
