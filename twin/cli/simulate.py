"""``twin simulate``: open loop from a static equilibrium under the holding torque plus a programme."""

from __future__ import annotations

import argparse
import math
from functools import partial
from pathlib import Path

from model_builder.engines import make_plant
from model_builder.errors import ArgumentError
from twin.cli.checks import check_crank_angle, load_checked
from twin.cli.common import (Console, HelpFormatter, add_common, exit_code, number_type,
                             output_dir, stop_on_sigint)
from twin.cli.live import RealTime, add_foxglove_option, live_endpoint
from twin.loop.outputs import CsvStream
from twin.loop.torque_file import read_torque_file

DEFAULT_DURATION_S = 0.5
MAX_DURATION_S = 1e6


def add_parser(sub) -> None:
    p = sub.add_parser(
        "simulate", formatter_class=HelpFormatter,
        help="open loop from static equilibrium (holding torque + a constant or a file)",
        description="Open-loop run of a plant from its static equilibrium at --alpha0 under the "
                    "holding torque plus --torque or a --torque-file programme, one 2 ms "
                    "zero-order-hold interval (the spec's [controller].sampling_time_s) at a "
                    "time.\n\nWith --out DIR writes DIR/simulate.csv (t_s, torque_nm, alpha_rad, "
                    "c1_per_m, c2_per_m, c3_per_m; streamed, so a run of any length needs no "
                    "memory), DIR/run.mcap (the same as an MCAP log) and DIR/summary.json (status: completed, failed -- e.g. the "
                    "singular pose of the ERLS -- or interrupted, with everything up to there)."
                    "\n\nTorque file: CSV with a header naming t_s and torque_nm (or t, torque), "
                    "'#' comment lines, a BOM and spaces tolerated; times in s strictly "
                    "increasing, torques in N m added to the holding torque, interpolated "
                    "linearly, the last value held.")
    add_common(p, out="directory for simulate.csv and summary.json (default: write nothing)")
    p.add_argument("--alpha0", type=number_type(-180.0, 180.0), default=0.0, metavar="DEG",
                   help="initial crank angle (static equilibrium), deg")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--torque", type=number_type(), default=0.0, metavar="NM",
                   help="extra constant torque on top of the holding torque, N m")
    g.add_argument("--torque-file", type=Path, default=None, metavar="CSV",
                   help="torque programme added to the holding torque (format above)")
    p.add_argument("--duration", type=number_type(0.0, MAX_DURATION_S, lo_open=True),
                   default=None, metavar="S",
                   help=f"simulated time, s (default: the torque file's length, else "
                        f"{DEFAULT_DURATION_S:g} s)")
    add_foxglove_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from model_builder.rigid import gravity_torque_nm
    from twin.loop.experiments import TorqueStep
    console = Console(args)
    configuration = load_checked(args, console)
    spec = configuration.linkage
    alpha0 = math.radians(args.alpha0)
    check_crank_angle(spec, alpha0, "--alpha0", console)
    if args.torque_file is not None:
        name = args.torque_file
        programme = read_torque_file(name)
        duration = args.duration if args.duration is not None else programme.end_s
        if duration > programme.end_s + 1e-12:
            console.warn(f"--torque-file {name} ends at {programme.end_s:g} s; its last value "
                         f"({programme.torque_nm[-1]:g} N m) is held to {duration:g} s")
        peak_extra = float(max(abs(programme.torque_nm.min()), abs(programme.torque_nm.max())))
    else:
        programme = TorqueStep(args.torque, 0.0)
        duration = args.duration if args.duration is not None else DEFAULT_DURATION_S
        peak_extra = abs(args.torque)
    limit = configuration.controller.torque_limit_nm
    hold = gravity_torque_nm(spec, alpha0)
    if abs(hold) + peak_extra > limit:
        raise ArgumentError("--torque-file" if args.torque_file else "--torque",
                            f"holding torque {hold:.3f} N m plus {peak_extra:g} N m exceeds the "
                            f"motor's {limit:g} N m ([controller].torque_limit_nm)")
    live = live_endpoint(args)
    out = output_dir(args.out, console) if args.out is not None else None
    try:
        return _simulate(args, console, configuration, programme, duration, alpha0, out, live)
    except BaseException:
        if out is not None and not out.finished:
            out.discard()
        raise


def _simulate(args, console, configuration, programme, duration, alpha0, out, live) -> int:
    from model_builder.erls import ErlsPlant
    from twin.logs.run_log import link_points, RunLogger
    from twin.loop.experiments import OPEN_LOOP_COLUMNS, open_loop, warm_up
    spec = configuration.linkage
    tick = configuration.sampling_time_s
    plant = make_plant(args.model, spec, args.mesh)
    compile_s = warm_up(configuration, args.model)
    n_ticks = max(1, round(duration / tick))
    console.note(f"{args.model}: {n_ticks} ticks of {tick * 1e3:g} ms from alpha0 = "
                 f"{args.alpha0:g} deg")
    csv_stream = CsvStream(out.path / "simulate.csv", OPEN_LOOP_COLUMNS) if out else None
    logger = (RunLogger(out.path / "run.mcap" if out else None, configuration, live=live,
                        kind="open_loop") if out or live else None)
    pace = RealTime() if live is not None else None

    def links():
        """The ERLS plant's deformed links now (a copy of its state; Exudyn: the rigid pose)."""
        if not isinstance(plant, ErlsPlant):
            return None
        return partial(link_points, plant.model, plant.state[0])

    def sink(row: tuple[float, ...]) -> None:
        if csv_stream is not None:
            csv_stream.write(row)
        if logger is not None:
            logger.open_loop_row(row, links())
        if pace is not None:
            pace.wait(row[0])

    try:
        with stop_on_sigint() as stop, console.bar(n_ticks, "tick", "simulate") as bar:
            result = open_loop(plant, programme, duration, tick, alpha0_rad=alpha0,
                               sink=sink if logger else None, keep=False, stop=stop,
                               progress=lambda done, total: bar.update(done - bar.n))
    finally:
        if csv_stream is not None:
            csv_stream.close()
        if logger is not None:
            logger.close()
    last = result.rows[-1]
    report = {"status": result.status, "message": result.message, "model": args.model,
              "t_end": float(last[0]), "alpha_end_rad": float(last[2]),
              "holding_torque_nm": result.holding_torque_nm, "ticks": result.n_ticks,
              "steps": result.n_steps, "wall_time_s": result.wall_time_s,
              "compile_time_s": compile_s}
    if out is not None:
        report["out"] = str(out.finish(report))
    if result.status == "failed":
        console.warn(f"the run stopped at t = {last[0]:.4f} s: {result.message}")
    if result.status == "interrupted":
        console.warn(f"interrupted at t = {last[0]:.4f} s"
                     + (f"; kept {report['out']}" if out else ""))
    if args.json:
        console.emit_json(report)
    else:
        ratio = last[0] / result.wall_time_s if result.wall_time_s > 0 else math.inf
        print(f"{result.status}: t_end {last[0]:.4f} s  alpha_end {math.degrees(last[2]):.4f} "
              f"deg  wall {result.wall_time_s:.3f} s ({ratio:.1f}x real time)  "
              f"steps {result.n_steps}" + (f"  -> {report['out']}" if out else ""))
    return exit_code(result.status)
