"""Set-up of each worker process of the embedded cluster (a Dask preload module).

A Ctrl-C in a terminal reaches every process of the foreground group, the spawned workers too;
the client alone handles it (it stops submitting, keeps what finished, closes the cluster), so
the workers ignore SIGINT instead of each printing a KeyboardInterrupt traceback.
"""

from __future__ import annotations

import signal
import threading


def dask_setup(worker) -> None:
    """Called by Dask in the worker process when the worker starts."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
