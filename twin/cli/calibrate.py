"""``twin calibrate``: fit spec numbers to a rig's logs (docs/calibration.md)."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import numpy as np

from model_builder.engines import OBSERVER_MODELS
from model_builder.errors import ArgumentError
from twin.calibration.parameters import ALIASES, DEFAULT_HORIZON_S, parse_names
from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_OK, Console,
                             HelpFormatter, add_common, count_type, number_type,
                             stop_on_sigint)
from twin.cli.sweep import add_cluster_options, warn_cluster_options
from twin.loop.outputs import OutputDir, check_output_dir
from validation.paper import TABLE4_EXPERIMENTAL

TABLE4_TARGETS = {k: getattr(TABLE4_EXPERIMENTAL, k) for k in
                  ("overshoot_pct", "settling_time_s", "rise_time_s", "response_time_s")}


def add_parser(sub) -> None:
    p = sub.add_parser(
        "calibrate", formatter_class=HelpFormatter,
        help="fit spec numbers (EJ, friction, masses, damping) to a rig's MCAP logs",
        description="Fits the ERLS twin (the lockstep twin's mesh and step) to the frames of "
                    "LOG.mcap (twin run / twin step --out DIR writes DIR/run.mcap): every move "
                    "from rest is a segment over which the twin, started at static equilibrium "
                    "at the rig's angle, is driven open loop by the torque the rig delivered; "
                    "its crank angle, C1 and C3 are compared with the rig's frames in units of "
                    "their noise. scipy least squares on the parameters the logs determine "
                    "(the others are reported and left at the spec's value), Jacobians on Dask."
                    "\n\nWrites DIR/calibrated.toml (the spec, only the fitted numbers "
                    "changed, each with its old value in a comment), DIR/report.json, "
                    "DIR/summary.json, DIR/figures/rig_vs_twin*.png and residuals.png.\n\n"
                    "Parameters (--params): dotted spec paths or "
                    + ", ".join(ALIASES) + ".\n\n--table4: instead, the motor friction "
                    "(and --params) that make the simulated step reproduce Table 4's "
                    "experimental row.")
    p.add_argument("logs", nargs="*", type=Path, metavar="LOG.mcap",
                   help="run logs of the rig (at least one, unless --table4)")
    p.add_argument("--params", default=None, metavar="NAMES",
                   help="comma-separated parameters to fit (default: the three links' EJ, "
                        "Coulomb and viscous friction, the masses at B and C, the "
                        "stiffness-proportional damping; with --table4: coulomb,viscous)")
    add_common(p, model=False, out="folder for the calibrated spec, report and figures "
                                   "(default: ./NAME.calibration, NAME the first log's)")
    add_cluster_options(p)
    p.add_argument("--serial", action="store_true",
                   help="run the twin in this process instead of on Dask")
    p.add_argument("--horizon", type=number_type(0.05, 5.0), default=DEFAULT_HORIZON_S,
                   metavar="S", help="length of each open-loop segment (s)")
    p.add_argument("--max-evaluations", type=count_type(1, 10000), default=40, metavar="N",
                   help="residual evaluations of the optimiser")
    p.add_argument("--no-lockstep", action="store_true",
                   help="skip the lockstep twin's residuals on the logs before and after")
    p.add_argument("--table4", action="store_true",
                   help="fit the step experiment to Table 4's experimental row instead")
    p.add_argument("--model", choices=OBSERVER_MODELS, default=None,
                   help="the twin fitted: erls, or erls-modal (the modal ERLS twin) (default: "
                        "the spec's [monitor.observer] model, else erls)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from twin.calibration.evaluate import residual_vector
    from twin.calibration.fit import fit
    from twin.calibration.report import report_table
    from twin.calibration.session import compare_lockstep, finish, prepare, write_outputs
    console = Console(args)
    if not args.serial:
        warn_cluster_options(args, console)
    if args.table4:
        return _table4(args, console)
    if not args.logs:
        raise ArgumentError("LOG.mcap", "expected at least one log (or --table4)")
    out_path = args.out if args.out is not None else Path(f"{args.logs[0].stem}.calibration")
    check_output_dir(out_path)
    prepared = prepare(args.logs, args.spec, parse_names(args.params), args.horizon,
                       args.model)
    data = prepared.problem.data
    console.note(f"{len(data.segments)} segments from {len(args.logs)} log(s), "
                 f"{len(prepared.problem.parameters)} parameters")
    # The base spec's residuals here first: this compiles the twin's machine code once, and
    # the cluster's workers then load it from the cache instead of compiling it each.
    start = residual_vector(prepared.problem, np.zeros(len(prepared.problem.parameters)))
    with stop_on_sigint() as stop, _evaluator(args, prepared, stop, console) as evaluate:
        result = fit(prepared.problem, evaluate, stop=stop, progress=console.note,
                     max_evaluations=args.max_evaluations, start_residuals=start)
    text, summary = finish(prepared, result)
    if not args.no_lockstep and result.status == "completed":
        console.note("lockstep twin on the logs, base and calibrated spec")
        summary["lockstep"] = compare_lockstep(prepared, text)
    out = OutputDir(out_path)
    try:
        files = write_outputs(out.path, prepared, result, text, summary)
        summary["files"] = [f.name if f.parent == out.path else f"figures/{f.name}"
                            for f in files]
        summary["out"] = str(out.finish(summary))
    except BaseException:
        out.discard()
        raise
    if args.json:
        console.emit_json(summary)
    else:
        print(report_table(summary))
        if "lockstep" in summary:
            print(_lockstep_lines(summary["lockstep"]))
        print(f"calibrated spec, report and figures in {summary['out']}")
    if result.status == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_OK


@contextlib.contextmanager
def _evaluator(args, prepared, stop, console):
    """The twin's evaluations: on Dask (embedded cluster or --scheduler), or in-process."""
    from twin.calibration.fit import dask_evaluator, serial_evaluator
    from twin.studies.runner import study_client
    if args.serial:
        yield serial_evaluator()
        return
    with study_client(args.scheduler, args.workers) as client:
        console.note(f"twin runs on Dask, scheduler {client.scheduler_info()['address']}")
        yield dask_evaluator(client, stop)


def _lockstep_lines(lockstep: dict) -> str:
    before, after = lockstep["before"], lockstep["after"]
    lines = ["lockstep twin on the logs (rerun)      base spec   calibrated"]
    for key in ("alpha_sectors", "c1_per_m", "c3_per_m", "torque_disturbance_nm"):
        lines.append(f"  {key:<34}{before[key]:>11.4g}{after[key]:>12.4g}")
    lines.append(f"  events: {len(before['events'])} / {len(after['events'])}")
    return "\n".join(lines)


def _table4(args, console) -> int:
    from twin.calibration.table4 import table4_fit, table4_table
    from twin.loop.configuration import load_configuration
    from twin.loop.experiments import warm_up
    from twin.studies.runner import study_client
    names = parse_names(args.params or "coulomb,viscous")
    configuration = load_configuration(args.spec)
    engine = args.model or configuration.observer.model
    warm_up(configuration, engine)             # the workers load the machine code it compiles
    with stop_on_sigint() as stop, contextlib.ExitStack() as stack:
        client = None if args.serial else stack.enter_context(
            study_client(args.scheduler, args.workers))
        outcome = table4_fit(args.spec, names, TABLE4_TARGETS, client, stop=stop,
                             progress=console.note, max_evaluations=args.max_evaluations,
                             engine=engine)
    if args.out is not None:
        out = OutputDir(args.out)
        (out.path / "table4.toml").write_text(outcome["spec_text"], encoding="utf-8")
        outcome["out"] = str(out.finish({k: v for k, v in outcome.items() if k != "spec_text"}))
    shown = {k: v for k, v in outcome.items() if k != "spec_text"}
    if args.json:
        console.emit_json(shown)
    else:
        print(table4_table(shown))
    if outcome["status"] == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_OK if outcome["status"] == "completed" else EXIT_CHECK_FAILED
