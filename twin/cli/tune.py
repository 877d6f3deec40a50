"""``twin tune``: controller gains by CMA-ES, robust over sampled plants, re-checked on Exudyn."""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path

from twin.cli.common import EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_OK, Console, stop_on_sigint
from twin.cli.sweep import add_study_command, warn_cluster_options
from twin.loop.outputs import OutputDir


SEARCH_ENGINES = ("erls", "erls-modal")
"""The engines the search can run on (Exudyn re-checks its start and its result)."""


def add_parser(sub) -> None:
    add_study_command(
        sub, "tune", help_text="controller gains by CMA-ES, robust over sampled plants (Dask)",
        description="Tunes the gains TUNE.toml names (any of Kp, Kd, Ki, Kc1, Kc3) from the "
                    "spec's (the paper's) to minimise the worst settling time over the "
                    "nominal plant and the sampled ones, subject to overshoot, peak torque "
                    "and no limit cycle on every plant (docs/studies.md). Every (design, "
                    "plant) run is one Dask task. Re-checks the start and the tuned gains on "
                    "Exudyn and prints both. Writes DIR/tuned.toml (the spec with the tuned "
                    "gains), DIR/convergence.png, DIR/evaluations.parquet and "
                    "DIR/summary.json.",
        file_dest="tune", file_metavar="TUNE.toml", file_help="tuning file",
        out_help="output folder (default: ./NAME.tune, NAME from the file); written whole "
                 "when the command ends", run=run,
        models=SEARCH_ENGINES, model_help="the engine the search runs on, replacing the "
                                          "tuning file's [experiment] engine (the re-check "
                                          "stays on Exudyn)")


def run(args: argparse.Namespace) -> int:
    import pyarrow.parquet as pq
    from twin.studies.runner import study_client
    from twin.studies.task import run_one
    from twin.studies.tune_file import load_tune
    from twin.studies.tune_run import (convergence_figure, dask_evaluator, evaluations_table,
                                       run_designs, tune_summary, tuned_meets_constraints,
                                       tuned_spec_text)
    from twin.studies.tuning import tune
    console = Console(args)
    problem = load_tune(args.tune, args.spec)
    if args.model is not None:
        problem = replace(problem, experiment=replace(problem.experiment, engine=args.model))
    warn_cluster_options(args, console)
    out = OutputDir(args.out if args.out is not None else Path(f"{problem.name}.tune"))
    t0 = time.perf_counter()
    try:
        with stop_on_sigint() as stop:
            console.note(f"{problem.name}: {', '.join(g.name for g in problem.gains)} over "
                         f"{len(problem.plants)} plants, CMA-ES population "
                         f"{problem.optimizer.population}, up to "
                         f"{problem.optimizer.max_generations} generations")
            run_one(problem.experiment, problem.spec_text, problem.start, 0)
            exudyn = None
            with study_client(args.scheduler, args.workers) as client:
                with console.bar(problem.optimizer.max_generations, "generation",
                                 problem.name) as bar:
                    def progress(generation: int, best) -> None:
                        bar.update(1)
                        bar.set_postfix_str(f"best {best.verdict.score:.3f} s")
                    result = tune(problem, dask_evaluator(client, problem, stop), stop=stop,
                                  on_generation=progress)
                if not result.interrupted:
                    console.note("re-checking the start and the tuned gains on Exudyn")
                    plants = (range(len(problem.plants)) if problem.exudyn_plants == "all"
                              else range(1))
                    exudyn = run_designs(client, problem, [problem.start, result.best.gains],
                                         engine="exudyn", plants=plants, stop=stop)
                    if stop():
                        result.interrupted, exudyn = True, None
        summary = tune_summary(problem, result, exudyn, time.perf_counter() - t0)
        note = (f"tuned {', '.join(problem.start)}: worst settling "
                f"{summary['erls']['tuned']['worst_settling_time_s']:.3f} s over "
                f"{len(problem.plants)} plants (start: "
                f"{summary['erls']['start']['worst_settling_time_s']:.3f} s)")
        (out.path / "tuned.toml").write_text(
            tuned_spec_text(problem, result.best.gains, note), encoding="utf-8")
        convergence_figure(problem, result, out.path / "convergence.png")
        pq.write_table(evaluations_table(problem, result), out.path / "evaluations.parquet")
        summary["out"] = str(out.finish(summary))
    except BaseException:
        if not out.finished:
            out.discard()
        raise
    if args.json:
        console.emit_json(summary)
    else:
        print(tune_table(summary))
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if tuned_meets_constraints(summary) else EXIT_CHECK_FAILED


def _fmt(value, spec: str = ".4g") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return format(value, spec)


def tune_table(summary: dict) -> str:
    """The human table: the spec's and the tuned gains side by side, on ERLS and Exudyn."""
    lines = [f"{summary['tune']}: {summary['status']} after {summary['n_generations']} "
             f"generations ({summary['n_designs']} designs, {summary['n_runs']} runs, "
             f"{summary['wall_time_s']:.0f} s; {summary['stop_reason']})",
             f"{'':<34}{'start (spec)':>14}{'tuned':>14}"]
    for name, g in summary["gains"].items():
        lines.append(f"{name:<34}{_fmt(g['start']):>14}{_fmt(g['tuned']):>14}")
    rows = (("worst settling time (s)", "worst_settling_time_s"),
            ("worst overshoot (%)", "worst_overshoot_pct"),
            ("worst peak torque (N m)", "worst_peak_torque_nm"),
            ("worst torque asked for (N m)", "worst_peak_demand_nm"),
            ("limit cycle", "limit_cycle"), ("meets the constraints", "meets_constraints"))
    blocks = [(f"ERLS, {summary['erls']['n_plants']} plants", summary["erls"])]
    if summary["exudyn"] is not None:
        blocks.append((f"Exudyn, {summary['exudyn']['plants']} plant(s)", summary["exudyn"]))
    for title, block in blocks:
        lines.append(title)
        for label, key in rows:
            lines.append(f"  {label:<32}{_fmt(block['start'][key]):>14}"
                         f"{_fmt(block['tuned'][key]):>14}")
    c = summary["constraints"]
    lines.append(f"constraints: overshoot < {c['max_overshoot_pct']:g} %, torque asked for < "
                 f"{c['max_peak_torque_nm']:g} N m, no limit cycle, every run settles; "
                 f"files in {summary.get('out', '-')}")
    return "\n".join(lines)
