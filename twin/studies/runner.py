"""Runs of a study on dask.distributed: an embedded loopback LocalCluster or a running scheduler.

Runs are batched, several to a task (:func:`auto_runs_per_task`: Dask costs ~2-2.5 ms per task
here, a step run ~0.1 s), submitted at once and taken as they finish (``as_completed``, polled so
that a stop request is seen within :data:`POLL_S`).  Each finished task's rows go to a callback
at once (the sweep writes them to a part file) and the future is released, so a worker that dies
later holds no finished result that would have to be recomputed.  A worker killed mid-task is
replaced by its nanny and the task runs again; a task whose runs kill their worker
``distributed.scheduler.allowed-failures`` + 1 times (or that fails outside the runs) is
reported as lost, its runs left for a later resume.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from model_builder.errors import ArgumentError
from twin.loop.experiments import Stop, never
from twin.studies.plan import Experiment, RunSpec
from twin.studies.task import run_batch

POLL_S = 0.05
CONNECT_TIMEOUT_S = 10.0
MAX_RUNS_PER_TASK = 16
TASKS_PER_WORKER = 8          # enough tasks for the last ones to balance across workers
# Measured here (benchmarks/study_scaling.py): a step run ~0.07 s, Dask ~4-6 ms per task.
RUN_COST_S = 0.07
TASK_OVERHEAD_S = 0.005
WORKER_SETUP = "twin.studies.worker_setup"   # embedded workers leave Ctrl-C to the client
Rows = list[dict[str, Any]]


def default_workers() -> int:
    """Cores this process may use (the default size of the embedded cluster)."""
    return len(os.sched_getaffinity(0))


def auto_runs_per_task(n_runs: int, n_workers: int) -> int:
    """Runs per task: about :data:`TASKS_PER_WORKER` tasks per worker, but enough runs per task
    that the one scheduler keeps pace with all workers (``n_workers`` tasks per
    :data:`RUN_COST_S` at :data:`TASK_OVERHEAD_S` each), and at most :data:`MAX_RUNS_PER_TASK`
    (~1 s of step runs)."""
    balance = math.ceil(n_runs / (TASKS_PER_WORKER * n_workers))
    scheduler = math.ceil(n_workers * TASK_OVERHEAD_S / RUN_COST_S)
    return max(1, min(MAX_RUNS_PER_TASK, max(balance, scheduler)))


@contextmanager
def study_client(scheduler: str | None = None, n_workers: int | None = None):
    """A :class:`distributed.Client`, closed (with its cluster) on every exit.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:PORT``); else an embedded
        :class:`~distributed.LocalCluster` of ``n_workers`` single-threaded worker processes,
        scheduler, workers and dashboard bound to 127.0.0.1 (the dashboard on a free port).
    n_workers : int, optional
        Default: :func:`default_workers`.

    Raises
    ------
    ArgumentError
        When the scheduler cannot be reached.
    """
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ArgumentError("--scheduler", f"cannot connect to {scheduler!r}: "
                                f"{exc}") from None
        with client:
            yield client
        return
    # Workers would get MALLOC_TRIM_THRESHOLD_=65536, which slows numpy code with large
    # temporaries (notes/dask.md); the study's tasks are the product path, run as the CLI runs it.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        cluster = LocalCluster(n_workers=n_workers or default_workers(), threads_per_worker=1,
                               processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", preload=[WORKER_SETUP])
    with cluster, Client(cluster) as client:
        yield client


class Stopped(Exception):
    """``stop()`` asked to stop while tasks ran (the unfinished ones were cancelled)."""


def results_in_order(client, fn: Callable[..., Any], calls: Sequence[tuple],
                     stop: Stop = never) -> list[Any]:
    """``[fn(*args) for args in calls]``, one task each on ``client``'s cluster, polled every
    :data:`POLL_S` for ``stop()``; the futures are released whatever happens.

    Raises
    ------
    Stopped
        When ``stop()`` asks before every task finished.
    """
    futures = [client.submit(fn, *args, pure=False) for args in calls]
    try:
        while not all(f.done() for f in futures):
            if stop():
                raise Stopped
            time.sleep(POLL_S)
        return [f.result() for f in futures]
    finally:
        client.cancel([f for f in futures if not f.done()])
        for f in futures:
            f.release()


def n_workers_of(client) -> int:
    """Workers the scheduler knows now (at least 1: an adaptive cluster may have none yet)."""
    return max(1, len(client.scheduler_info().get("workers", {})))


@dataclass
class Execution:
    """What one execution did.

    Attributes
    ----------
    n_submitted : int
        Runs submitted.
    n_done : int
        Runs whose rows came back.
    n_tasks : int
        Tasks submitted.
    lost : dict
        Run id -> why its task gave no rows (left for a resume).
    interrupted : bool
        ``stop()`` asked to stop; the tasks not yet finished were cancelled.
    wall_time_s : float
    """

    n_submitted: int = 0
    n_done: int = 0
    n_tasks: int = 0
    lost: dict[int, str] = field(default_factory=dict)
    interrupted: bool = False
    wall_time_s: float = 0.0


def batches(runs: Sequence[RunSpec], size: int) -> list[list[RunSpec]]:
    """``runs`` in consecutive groups of ``size`` (the last one shorter)."""
    return [list(runs[i:i + size]) for i in range(0, len(runs), size)]


def execute(client, experiment: Experiment, spec_text: str, spec_sha256: str,
            runs: Sequence[RunSpec], runs_per_task: int, on_rows: Callable[[Rows], None],
            stop: Stop = never) -> Execution:
    """Run ``runs`` on the cluster of ``client``; ``on_rows`` gets each task's rows as it ends.

    Returns when every task has ended or been lost, or when ``stop()`` returns true (the
    unfinished tasks are then cancelled).
    """
    from distributed import as_completed

    t0 = time.perf_counter()
    outcome = Execution(n_submitted=len(runs))
    pending = {client.submit(run_batch, experiment, spec_text, spec_sha256, group,
                             pure=False): group for group in batches(runs, runs_per_task)}
    outcome.n_tasks = len(pending)
    finished = as_completed(list(pending))
    try:
        while not finished.is_empty():
            if stop():
                outcome.interrupted = True
                break
            ready = finished.next_batch(block=False)
            if not ready:
                time.sleep(POLL_S)
            for future in ready:
                group = pending.pop(future)
                try:
                    rows = future.result()
                except Exception as exc:  # KilledWorker, a worker without the package, ...
                    outcome.lost.update({r.run_id: f"{type(exc).__name__}: {exc}"
                                         for r in group})
                    continue
                finally:
                    future.release()
                on_rows(rows)
                outcome.n_done += len(rows)
    finally:
        if pending:
            client.cancel(list(pending))
    outcome.wall_time_s = time.perf_counter() - t0
    return outcome


def run_serial(experiment: Experiment, spec_text: str, spec_sha256: str,
               runs: Sequence[RunSpec]) -> Iterator[dict[str, Any]]:
    """The same rows, in this process, one run after the other (no Dask)."""
    for run in runs:
        yield from run_batch(experiment, spec_text, spec_sha256, [run])
