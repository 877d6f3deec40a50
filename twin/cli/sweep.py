"""``twin sweep``: a parameter study on Dask, streamed to Parquet, resumable, with figures."""

from __future__ import annotations

import argparse
import math
import re
from dataclasses import replace
from pathlib import Path

from model_builder.engines import ENGINES
from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_OK, Console,
                             HelpFormatter, add_common, count_type, stop_on_sigint)

_ADDRESS = re.compile(r"^[a-z][a-z0-9+]*://[^\s/]+:\d+$")


def scheduler_type(text: str) -> str:
    """``tcp://HOST:PORT`` (any Dask protocol), checked at parse time."""
    if not _ADDRESS.match(text):
        raise argparse.ArgumentTypeError(f"expected a scheduler address like "
                                         f"tcp://127.0.0.1:8786, got {text!r}")
    return text


def add_study_command(sub, name: str, *, help_text: str, description: str, file_dest: str,
                      file_metavar: str, file_help: str, out_help: str, run,
                      models: tuple[str, ...], model_help: str) -> None:
    """A command over a study-like file (``twin sweep``, ``twin tune``): the file (``args.<
    file_dest>``), the common options, --spec replacing the file's base spec, --model (one of
    ``models``, default None: the file's [experiment] engine), the cluster options."""
    p = sub.add_parser(name, formatter_class=HelpFormatter, help=help_text,
                       description=f"{description}\n\n--spec replaces the {file_help}'s base "
                                   f"spec.")
    p.add_argument(file_dest, type=Path, metavar=file_metavar, help=f"the {file_help}")
    add_common(p, model=False, out=out_help)
    p.add_argument("--model", choices=models, default=None, help=model_help)
    p.set_defaults(spec=None)
    add_cluster_options(p)
    p.set_defaults(func=run)


def add_cluster_options(p: argparse.ArgumentParser) -> None:
    """--scheduler and --workers of a command on Dask."""
    p.add_argument("--scheduler", type=scheduler_type, default=None, metavar="ADDR",
                   help="a running Dask scheduler (tcp://HOST:PORT; see docs/studies.md for "
                        "SLURM); default: an embedded LocalCluster on 127.0.0.1")
    p.add_argument("--workers", type=count_type(1, 1024), default=None, metavar="N",
                   help="worker processes of the embedded cluster (default: the cores this "
                        "process may use)")


def warn_cluster_options(args: argparse.Namespace, console: Console) -> None:
    """A word when --workers is given with --scheduler, which it does not apply to."""
    if args.scheduler is not None and args.workers is not None:
        console.warn("--workers is ignored with --scheduler (the cluster has its own)")


def add_parser(sub) -> None:
    add_study_command(
        sub, "sweep", help_text="a parameter study (grid or Monte Carlo) on Dask, results in "
                                "Parquet",
        description="Runs every point of STUDY.toml (any number of the spec by its TOML path, "
                    "as a grid or seeded Monte Carlo draws; docs/studies.md) on Dask and "
                    "streams each run's row -- Table 4 features, peak torque, C1/C3 decay, "
                    "first three modes, status -- to DIR/parts/*.parquet as it finishes. "
                    "Run it again with the same --out to resume: only the missing runs run. "
                    "At the end it writes DIR/results.parquet, DIR/figures/*.png "
                    "(by the study's shape: each feature against a grid's one parameter, "
                    "with the nominal and the sqrt(EJ) law of a link's mode; heat maps over "
                    "two; histograms of Monte Carlo draws) and DIR/summary.json.",
        file_dest="study", file_metavar="STUDY.toml", file_help="study file",
        out_help="the study's folder, kept between runs for resume (default: ./NAME.sweep, "
                 "NAME from the study file)", run=run,
        models=ENGINES, model_help="the engine every run uses, replacing the study's "
                                   "[experiment] engine (part of the plan: a folder holds one "
                                   "engine's runs)")


def run(args: argparse.Namespace) -> int:
    from twin.studies.plan import load_study
    from twin.studies.runner import Execution, n_workers_of, study_client
    from twin.studies.store import StudyFolder
    from twin.studies.sweep import finish_sweep, nominal_row, run_sweep
    console = Console(args)
    study = load_study(args.study, args.spec)
    if args.model is not None:
        study = replace(study, experiment=replace(study.experiment, engine=args.model))
    warn_cluster_options(args, console)
    out = args.out if args.out is not None else Path(f"{study.name}.sweep")
    with StudyFolder(out, study) as folder, stop_on_sigint() as stop:
        n_done = len(folder.finished_ids())
        remaining = study.n_runs - n_done
        console.note(f"{study.name}: {study.n_runs} runs of the {study.experiment.kind} "
                     f"experiment on {study.experiment.engine}, {n_done} already in {out}")
        nominal = nominal_row(study)
        execution, n_workers = Execution(), 0
        if remaining and not stop():
            with study_client(args.scheduler, args.workers) as client, \
                    console.bar(remaining, "run", study.name) as bar:
                n_workers = n_workers_of(client)
                execution, _ = run_sweep(study, folder, client, stop=stop,
                                         on_rows=lambda rows: bar.update(len(rows)))
        summary = finish_sweep(study, folder, execution, n_done, nominal, n_workers)
    if execution.lost:
        console.warn(f"{len(execution.lost)} runs lost (their tasks failed outside the runs: "
                     f"{next(iter(execution.lost.values()))}); run again to retry them")
    if summary["statuses"]["error"]:
        console.warn(f"{summary['statuses']['error']} runs raised an unexpected error "
                     f"(status 'error' in the results): {summary['messages'][0]}")
    if args.json:
        console.emit_json(summary)
    else:
        print(sweep_table(summary))
    if summary["status"] == "interrupted":
        return EXIT_INTERRUPTED
    ok = summary["status"] == "completed" and not summary["statuses"]["error"]
    return EXIT_OK if ok else EXIT_CHECK_FAILED


def _cell(value) -> str:
    return f"{value:>10.4g}" if value is not None and math.isfinite(value) else f"{'-':>10}"


def sweep_table(summary: dict) -> str:
    """The human summary: counts, each feature's spread beside the nominal run, elasticities."""
    from twin.studies.task import FEATURES
    s = summary["statuses"]
    rate = f", {summary['runs_per_s']:.2f} runs/s" if summary["runs_per_s"] else ""
    lines = [f"{summary['study']}: {summary['status']}, {summary['n_rows']} of "
             f"{summary['n_runs']} runs ({s['ok']} ok, {s['failed']} failed, {s['error']} "
             f"error); {summary['n_run_now']} run now on {summary['n_workers']} workers in "
             f"{summary['wall_time_s']:.1f} s{rate}, {summary['n_skipped']} already done",
             f"{'feature':<18}{'nominal':>10}{'min':>10}{'median':>10}{'max':>10}"]
    for name in FEATURES:
        spread = summary["features"][name]
        lines.append(f"{name:<18}{_cell(summary['nominal'][name])}{_cell(spread['min'])}"
                     f"{_cell(spread['median'])}{_cell(spread['max'])}")
    for path, values in summary["elasticities"].items():
        lines.append(f"d ln(feature) / d ln({path}):")
        lines.append("  " + ", ".join(f"{name} {v:+.3g}" for name, v in values.items()
                                      if v is not None and math.isfinite(v)))
    lines.append(f"results, figures and summary.json in {summary['out']}")
    return "\n".join(lines)
