"""A parameter sweep: the runs of a study a folder does not hold yet, streamed into it, summarised.

:func:`run_sweep` resumes (only the runs without a row are submitted), :func:`finish_sweep`
writes ``results.parquet``, the figures and ``summary.json``.  The command ``twin sweep`` is a
thin layer over these two; tests and benchmarks call them directly.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from twin.loop.experiments import Stop, never
from twin.studies.figures import study_figures
from twin.studies.plan import Study
from twin.studies.runner import (Execution, Rows, auto_runs_per_task, execute, n_workers_of)
from twin.studies.store import StudyFolder
from twin.studies.summary import elasticities, feature_spread, status_counts
from twin.studies.task import run_one

N_MESSAGES = 5


def nominal_row(study: Study) -> dict[str, Any]:
    """The experiment on the base spec, in this process (it also compiles the machine code the
    workers then load from the cache)."""
    return run_one(study.experiment, study.spec_text, {}, study.seed)


def run_sweep(study: Study, folder: StudyFolder, client, *, stop: Stop = never,
              on_rows: Callable[[Rows], None] | None = None,
              runs_per_task: int | None = None) -> tuple[Execution, int]:
    """Run, on ``client``'s cluster, every run of ``study`` that ``folder`` has no row for.

    Each finished task's rows are written to a part file before ``on_rows`` sees them.
    Returns the execution and the number of runs that were already done.
    """
    done = folder.finished_ids()
    todo = [r for r in study.runs() if r.run_id not in done]
    per_task = (runs_per_task or study.runs_per_task
                or auto_runs_per_task(len(todo), n_workers_of(client)))

    def sink(rows: Rows) -> None:
        folder.write_rows(rows)
        if on_rows is not None:
            on_rows(rows)

    execution = execute(client, study.experiment, study.spec_text, study.spec_sha256, todo,
                        per_task, sink, stop)
    return execution, len(done)


def sweep_status(study: Study, n_rows: int, execution: Execution) -> str:
    """``completed`` (a row for every run), ``interrupted``, or ``incomplete`` (runs lost)."""
    if n_rows == study.n_runs:
        return "completed"
    return "interrupted" if execution.interrupted else "incomplete"


def finish_sweep(study: Study, folder: StudyFolder, execution: Execution, n_skipped: int,
                 nominal: dict[str, Any], n_workers: int) -> dict[str, Any]:
    """Write ``results.parquet``, the figures and ``summary.json``; returns the summary."""
    table = folder.read()
    figures_dir = folder.path / "figures"
    figures_dir.mkdir(exist_ok=True)
    figures: list[Path] = [folder.write_results()]
    if table.num_rows:
        figures += study_figures(study, table, nominal, figures_dir)
    statuses = status_counts(table)
    failed = [m for s, m in zip(table.column("status").to_pylist(),
                                table.column("message").to_pylist()) if s != "ok"]
    summary = {
        "study": study.name, "source": study.source, "spec": study.spec_source,
        "spec_sha256": study.spec_sha256, "plan_sha256": folder.plan_sha256,
        "out": str(folder.path), "status": sweep_status(study, table.num_rows, execution),
        "n_runs": study.n_runs, "n_rows": table.num_rows, "n_skipped": n_skipped,
        "n_run_now": execution.n_done, "n_lost": len(execution.lost),
        "lost": dict(list(execution.lost.items())[:N_MESSAGES]),
        "statuses": statuses, "messages": failed[:N_MESSAGES],
        "n_workers": n_workers, "n_tasks": execution.n_tasks,
        "wall_time_s": execution.wall_time_s,
        "runs_per_s": (execution.n_done / execution.wall_time_s
                       if execution.wall_time_s > 0 else None),
        "nominal": nominal, "features": feature_spread(table),
        "elasticities": elasticities(table, study.parameter_paths),
        "files": [str(p.relative_to(folder.path)) for p in figures],
    }
    folder.write_json("summary.json", summary)
    return summary
