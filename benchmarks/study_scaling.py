"""Study throughput on Dask: serial cost, 1 and 2 workers, per-task overhead, 1,000-run sweep.

Measured in one run, side by side (the machine's 2 cores are shared with other jobs, so only
numbers from the same run are comparable):

1. the serial per-run cost: Monte Carlo step runs (ERLS, the spec's mesh, modes included) one
   after the other in this process;
2. Dask's overhead per task: trivial tasks (``abs``) through the same submit / as_completed /
   release loop the studies use, on 1 and on 2 workers;
3. throughput (runs/s) of the same runs on an embedded LocalCluster of 1 and of 2 workers, with
   the study's batching (:func:`twin.studies.runner.auto_runs_per_task`) and, for comparison,
   one run per task;
4. the goal: a 1,000-run step sweep end to end (cluster start, Parquet parts, results file,
   figures) on 2 workers, through :mod:`twin.studies.sweep` as ``twin sweep`` runs it;
5. the prediction for 64 workers: ``runs/s = min(N / (c + s / b), b / s, b / p)`` with c the
   per-run cost one worker achieves under Dask, s the measured per-task overhead (the larger of
   the 1- and 2-worker figures; paid serially by the one scheduler), p the client's time to
   write one part file, b the runs per task the study would choose for 1,000 runs on 64
   workers; assumes one dedicated core per worker of this speed and a network whose latency
   the batching hides.

Run: ``.venv/bin/python benchmarks/study_scaling.py [--runs 1000] [--json]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from twin.studies.plan import load_study  # noqa: E402
from twin.studies.runner import (auto_runs_per_task, execute, n_workers_of,  # noqa: E402
                                 run_serial, study_client)
from twin.studies.store import StudyFolder  # noqa: E402
from twin.studies.sweep import finish_sweep, nominal_row, run_sweep  # noqa: E402
from twin.studies.task import run_one  # noqa: E402

STUDY = """name = "scaling"
description = "Monte Carlo step runs for benchmarks/study_scaling.py"
[sampling]
method = "monte_carlo"
seed = 12
n_runs = {n_runs}
[parameters."links.follower.flexural_stiffness_nm2"]
distribution = "uniform"
relative = [-0.1, 0.1]
[parameters."links.crank.flexural_stiffness_nm2"]
distribution = "uniform"
relative = [-0.1, 0.1]
[parameters."joints.mass_b_kg"]
distribution = "uniform"
relative = [-0.2, 0.2]
[parameters."joints.mass_c_kg"]
distribution = "uniform"
relative = [-0.2, 0.2]
[parameters."damping.mass_proportional_1_per_s"]
distribution = "uniform"
relative = [-0.5, 0.5]
"""
N_TRIVIAL = 1000
PREDICT_WORKERS = 64


def note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def trivial_overhead_s(client, n_tasks: int) -> float:
    """Wall time per trivial task through submit + as_completed + result + release."""
    from distributed import as_completed
    t0 = time.perf_counter()
    futures = [client.submit(abs, -i, pure=False) for i in range(n_tasks)]
    for future in as_completed(futures):
        future.result()
        future.release()
    return (time.perf_counter() - t0) / n_tasks


def dask_rate(client, study, runs, per_task: int) -> dict:
    """Runs/s of ``runs`` on the cluster (cluster already up), ``per_task`` runs per task."""
    n = 0

    def count(rows) -> None:
        nonlocal n
        n += len(rows)

    ex = execute(client, study.experiment, study.spec_text, study.spec_sha256, runs, per_task,
                 count)
    assert n == len(runs) and not ex.lost, ex
    return {"runs": len(runs), "runs_per_task": per_task, "n_tasks": ex.n_tasks,
            "wall_s": ex.wall_time_s, "runs_per_s": len(runs) / ex.wall_time_s}


def measure(n_sweep: int, n_serial: int, n_dask: int, work: Path) -> dict:
    path = work / "scaling.toml"
    path.write_text(STUDY.format(n_runs=max(n_sweep, n_dask, n_serial)), encoding="utf-8")
    study = load_study(path)
    runs = study.runs()
    t0 = time.perf_counter()
    nominal_row(study)
    result: dict = {"compile_or_load_s": time.perf_counter() - t0}

    t0 = time.perf_counter()
    rows = list(run_serial(study.experiment, study.spec_text, study.spec_sha256,
                           runs[:n_serial]))
    serial_s = time.perf_counter() - t0
    task_s = np.array([r["wall_time_s"] for r in rows])
    result["serial"] = {"runs": n_serial, "per_run_s": serial_s / n_serial,
                        "per_run_p50_s": float(np.median(task_s)),
                        "statuses": sorted({r["status"] for r in rows})}
    note(f"serial: {serial_s / n_serial * 1e3:.1f} ms per run ({n_serial} runs)")

    for n_workers in (1, 2):
        t0 = time.perf_counter()
        with study_client(None, n_workers) as client:
            start_s = time.perf_counter() - t0
            # Each worker's first run imports the package and loads the machine code: timed
            # apart, so that the rates below are the steady state a long study runs at.
            t0 = time.perf_counter()
            client.run(run_one, study.experiment, study.spec_text, {}, 0)
            warm_s = time.perf_counter() - t0
            subset = runs[:n_dask * n_workers // 2]
            batched = auto_runs_per_task(len(subset), n_workers)
            entry = {"cluster_start_s": start_s, "worker_first_run_s": warm_s,
                     "trivial_task_overhead_s": trivial_overhead_s(client, N_TRIVIAL),
                     "batched": dask_rate(client, study, subset, batched),
                     "one_run_per_task": dask_rate(client, study, subset, 1)}
        result[f"workers_{n_workers}"] = entry
        note(f"{n_workers} worker(s): start {start_s:.2f} s, first run {warm_s:.2f} s, "
             f"trivial task {entry['trivial_task_overhead_s'] * 1e3:.2f} ms, "
             f"{entry['batched']['runs_per_s']:.2f} runs/s batched "
             f"({batched} per task), {entry['one_run_per_task']['runs_per_s']:.2f} runs/s "
             f"one per task")

    w1, w2 = result["workers_1"], result["workers_2"]
    result["speedup_2_over_1"] = w2["batched"]["runs_per_s"] / w1["batched"]["runs_per_s"]
    per_task_s = max(w1["trivial_task_overhead_s"], w2["trivial_task_overhead_s"])

    t0 = time.perf_counter()
    sweep_study = replace(study, n_runs=n_sweep)
    with StudyFolder(work / "sweep", sweep_study) as folder:
        with study_client(None, 2) as client:
            execution, _ = run_sweep(sweep_study, folder, client)
            n_workers = n_workers_of(client)
        summary = finish_sweep(sweep_study, folder, execution, 0, {}, n_workers)
    total_s = time.perf_counter() - t0
    result["sweep"] = {"runs": n_sweep, "end_to_end_s": total_s,
                       "runs_s": execution.wall_time_s,
                       "runs_per_s": n_sweep / execution.wall_time_s,
                       "statuses": summary["statuses"], "goal_s": 120.0,
                       "goal_met": total_s < 120.0 and summary["status"] == "completed"}
    note(f"{n_sweep}-run sweep on 2 workers: {total_s:.1f} s end to end "
         f"({execution.wall_time_s:.1f} s of runs, {n_sweep / execution.wall_time_s:.2f} "
         f"runs/s); goal 120 s")

    c = 1.0 / w1["batched"]["runs_per_s"]
    b = auto_runs_per_task(n_sweep, PREDICT_WORKERS)
    part_s = part_write_s(study, rows, b, work / "parts-probe")
    bounds = {"workers": PREDICT_WORKERS / (c + per_task_s / b),
              "scheduler": b / per_task_s, "client_parquet": b / part_s}
    rate = min(bounds.values())
    result["prediction_64_workers"] = {
        "per_run_s": c, "per_task_overhead_s": per_task_s, "runs_per_task": b,
        "part_write_s": part_s, "bounds_runs_per_s": bounds, "runs_per_s": rate,
        f"sweep_{n_sweep}_runs_s": n_sweep / rate + c * b + w2["cluster_start_s"]}
    note(f"64 workers predicted: {rate:.0f} runs/s (bounds: "
         + ", ".join(f"{k} {v:.0f}" for k, v in bounds.items())
         + f"), {n_sweep}-run sweep ~{n_sweep / rate + c * b:.1f} s plus cluster start")
    return result


def part_write_s(study, rows, per_task: int, folder: Path, n_parts: int = 20) -> float:
    """Client time to write one part file of ``per_task`` rows (Parquet, fsync, rename)."""
    with StudyFolder(folder, study) as probe:
        t0 = time.perf_counter()
        for k in range(n_parts):
            batch = [{**r, "run_id": k * per_task + i} for i, r in
                     enumerate((rows * per_task)[:per_task])]
            probe.write_rows(batch)
        return (time.perf_counter() - t0) / n_parts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000, help="runs of the end-to-end sweep")
    parser.add_argument("--serial", type=int, default=60, help="serial runs")
    parser.add_argument("--dask", type=int, default=200,
                        help="runs per throughput measurement on 2 workers (half on 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="study-scaling-") as work:
        result = measure(args.runs, args.serial, args.dask, Path(work))
    if args.json:
        print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
