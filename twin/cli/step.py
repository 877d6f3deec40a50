"""``twin step``: the paper's closed-loop step experiment against Table 4 (Figs. 5-8)."""

from __future__ import annotations

import argparse
import contextlib
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from controller.config import load_controller_config
from model_builder.engines import make_plant
from model_builder.errors import ArgumentError
from twin.cli.checks import load_checked
from twin.cli.common import (Console, HelpFormatter, add_common, exit_code, output_dir,
                             stop_on_sigint)
from twin.cli.live import RealTime, add_foxglove_option, live_endpoint
from twin.loop.outputs import OutputDir, check_output_file, write_dict_rows
from validation.paper import table4_rows, table4_verdict

if TYPE_CHECKING:
    from twin.loop.experiments import StepRun


def add_parser(sub) -> None:
    p = sub.add_parser(
        "step", formatter_class=HelpFormatter,
        help="the paper's closed-loop step experiment (Table 4, Figs. 5-8)",
        description="Equilibrium at alpha = 0 held by the gravity compensator, a +45 deg step of "
                    "the reference at t = 0.1 s, 1.5 s of the paper's controller at 2 ms "
                    "(section 5). Prints the Table 4 features beside the paper's numerical and "
                    "experimental rows.\n\nWith --out DIR also runs the other case (with/without "
                    "vibration control) and writes DIR/step_with_vibration_control.csv, "
                    "DIR/step_without_vibration_control.csv (every tick and every torque term), "
                    "DIR/fig5_alpha.png .. fig8_torque.png, DIR/run.mcap (every tick of the "
                    "main case: the plant and its simulated sensors, every control term, the "
                    "scene) and DIR/summary.json. "
                    "Without --out it writes nothing.")
    add_common(p, out="directory for the CSVs, figures and summary.json (default: write "
                      "nothing)")
    p.add_argument("--no-vibration-control", action="store_true",
                   help="Kc1 = Kc3 = 0 (the paper's comparison case)")
    p.add_argument("--controller", type=Path, default=None, metavar="FILE.toml",
                   help="a TOML whose [controller] table replaces the spec's")
    p.add_argument("--view", action="store_true",
                   help="show the bending linkage live in meshcat (ERLS or modal ERLS model; a "
                        "browser page on 127.0.0.1); the run then goes at real time")
    p.add_argument("--html", type=Path, default=None, metavar="FILE",
                   help="write a self-contained meshcat animation of the run (ERLS or modal "
                        "ERLS model)")
    add_foxglove_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from twin.loop.experiments import run_step, warm_up
    console = Console(args)
    configuration = load_checked(args, console)
    if args.controller is not None:
        configuration = replace(configuration,
                                controller=load_controller_config(args.controller))
    if args.html is not None:
        check_output_file(args.html, "--html")
    live = live_endpoint(args)
    out = output_dir(args.out, console) if args.out is not None else None
    vib = not args.no_vibration_control
    failures: list[str] = []
    compile_s = warm_up(configuration, args.model)
    try:
        with stop_on_sigint() as stop:
            console.note(f"{args.model}: +45 deg step at 0.1 s, "
                         f"{'with' if vib else 'without'} vibration control "
                         f"(gains from {configuration.controller.source})")
            main_run = _main_run(args, configuration, out, console, vib, stop, live, failures)
            runs = [main_run]
            if out is not None and main_run.status == "completed":
                console.note(f"{args.model}: the {'without' if vib else 'with'} case for the "
                             f"overlays")
                runs.append(run_step(configuration, engine=args.model, mesh=args.mesh,
                                     vibration_control=not vib, stop=stop))
        summary = step_summary(main_run)
        summary["compile_time_s"] = compile_s
        if failures:
            summary.update(status="failed", failures=failures,
                           message="; ".join([main_run.message] * bool(main_run.message)
                                             + [f"could not write {f}" for f in failures]))
        if out is not None:
            _write_files(runs, out, console)
            summary["out"] = str(out.finish(summary))
    except BaseException:
        if out is not None and not out.finished:
            out.discard()
        raise
    if main_run.status != "completed":
        console.warn(f"the run {main_run.status} at t = "
                     f"{main_run.records[-1].t_s if main_run.records else 0:.3f} s: "
                     f"{main_run.message}")
    if args.json:
        console.emit_json(summary)
    else:
        print(step_table(main_run))
    return exit_code(summary["status"])


def _main_run(args, configuration, out, console, vib: bool, stop, live, failures: list[str]
              ) -> StepRun:
    """The main case, logged into ``out/run.mcap`` and/or streamed live, drawn when asked (a
    drawing that cannot be written is added to ``failures``)."""
    from twin.logs.run_log import RunLogger
    from twin.loop.experiments import run_step
    from twin.view.feed import ViewFeed
    drawing = args.view or args.html is not None
    if drawing and args.model == "exudyn":
        raise ArgumentError("--view/--html", "draw the ERLS model's shapes: use --model erls or "
                            "erls-modal, got exudyn")
    plant = make_plant(args.model, configuration.linkage, args.mesh)
    with contextlib.ExitStack() as stack:
        logger = (stack.enter_context(RunLogger(out.path / "run.mcap" if out else None,
                                                configuration, live=live, kind="step"))
                  if out is not None or live is not None else None)
        feed = (stack.enter_context(ViewFeed(configuration.linkage, plant.model.mesh,
                                             live=args.view, html=args.html, solid="plant"))
                if drawing else None)
        pace = RealTime() if args.view or live is not None else None

        def sink(rec) -> None:
            if logger is not None:
                logger.tick_record(rec)
            if feed is not None:
                feed.update(rec.t_s, plant)
            if pace is not None:
                pace.wait(rec.t_s)

        run = run_step(configuration, vibration_control=vib, plant=plant, stop=stop,
                       sink=sink if logger or feed else None)
        if feed is not None and args.html is not None:
            try:
                console.note(f"wrote {feed.close()}")
            except OSError as exc:
                failures.append(f"--html {args.html}: {exc.strerror or exc}")
                console.warn(f"could not write {failures[-1]}")
    return run


def step_summary(run: StepRun) -> dict:
    """The ``twin step --json`` object: Table 4 features, status, wall time."""
    from twin.loop.metrics import step_run_features
    features = vars(step_run_features(run)) if len(run.records) > 1 else {}
    return {**features, "status": run.status, "message": run.message,
            "engine": run.engine, "vibration_control": run.vibration_control,
            "wall_time_s": run.wall_time_s}


def step_table(run: StepRun) -> str:
    """The human table: this run beside Table 4's numerical and experimental rows."""
    from twin.loop.metrics import step_run_features
    features = step_run_features(run)
    lines = [f"step response, {run.engine}, {'with' if run.vibration_control else 'without'} "
             f"vibration control (times from the step at 0.1 s)",
             f"{'feature':<22}{'this run':>10}{'Table 4 num':>13}{'Table 4 exp':>13}"]
    for name, value, paper_num, paper_exp in table4_rows(vars(features)):
        cells = "".join(f"{v:>13.4g}" if v is not None else f"{'-':>13}"
                        for v in (paper_num, paper_exp))
        lines.append(f"{name:<22}{value:>10.4g}{cells}")
    if run.vibration_control:
        verdict = table4_verdict(features)
        failed = [k for k, c in verdict.items() if not c["passed"]]
        lines.append("Table 4 (numerical) reproduced within the tolerances"
                     if not failed else f"outside the Table 4 tolerances: {', '.join(failed)}")
    lines.append(f"wall time {run.wall_time_s:.3f} s for {run.experiment.duration_s:g} s "
                 f"simulated (JIT compilation excluded)")
    return "\n".join(lines)


def _write_files(runs: list[StepRun], out: OutputDir, console: Console) -> None:
    from validation.step_figures import step_figures
    for r in runs:
        name = "with" if r.vibration_control else "without"
        path = write_dict_rows(out.path / f"step_{name}_vibration_control.csv",
                               [rec.as_row() for rec in r.records])
        console.note(f"wrote {path.name}")
    if len(runs) == 2:
        ordered = sorted(runs, key=lambda r: not r.vibration_control)
        for path in step_figures(ordered, out.path):
            console.note(f"wrote {path.name}")
