"""``twin commission``: excite the rig, calibrate the twin on it, check the calibrated twin beside
it (docs/calibration.md)."""

from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hil.protocol import FrameStatus
from model_builder.errors import ArgumentError
from twin.calibration.commission import (CHECK_DURATION_S, DEFAULT_DURATION_S, RESIDUAL_KEYS,
                                         commissioning_reference, verdict)
from twin.calibration.parameters import DEFAULT_PARAMETERS
from twin.cli.checks import load_checked
from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_OK, Console,
                             HelpFormatter, add_common, count_type, number_type,
                             stop_on_sigint)
from twin.cli.run import Session, lockstep_session
from twin.cli.sweep import add_cluster_options, warn_cluster_options
from twin.loop.jsonio import dumps
from twin.loop.outputs import OutputDir

if TYPE_CHECKING:
    from twin.calibration.logs import LoadedLog
    from twin.lockstep.rig_run import FrameRecord
    from twin.logs.replay import LoggedFrame

DESCRIPTION = """\
Commissioning in one command, against a rig (--rig udp://HOST:PORT, control mode) or the built-in
emulator playing a rig profile (--profile FILE; default: hil/profiles/default.toml):

1. the excitation: the paper's controller takes the crank through a staircase of poses over the
   spec's operating range (0, 15, 30, 45 deg for the prototype), steps of both signs and three
   sizes each held 1.5 s, for --duration s (the paper's single step cannot tell viscous from
   Coulomb friction, nor a mass from the pose it is not moved from);
2. the calibration of `twin calibrate` on that log (the links' EJ, the friction, the masses,
   the damping; what the gauges cannot see is reported as not observable);
3. a short lockstep check: the twin on the calibrated spec beside the same rig (the default
   back-and-forth reference, 8 s), its residual RMS against the base spec's on the same frames,
   and the verdict (every gauge's residual no worse, no event raised).

Writes DIR/calibrated.toml, DIR/report.json (with --json on stdout: the report of `twin
calibrate --json` plus the check), DIR/summary.json, DIR/figures/, DIR/excitation/ and
DIR/check/ (each run's run.mcap, frames.csv, events.json).  Exit status 1 when the check fails."""


def add_parser(sub) -> None:
    p = sub.add_parser("commission", formatter_class=HelpFormatter,
                       help="excite the rig, calibrate the twin on it, check it beside the rig",
                       description=DESCRIPTION)
    add_common(p, model=False)
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for the calibrated spec, report, figures and both runs' logs")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--rig", default=None, metavar="udp://HOST:PORT",
                       help="the rig's address (default: start the built-in emulator)")
    where.add_argument("--profile", type=Path, default=None, metavar="FILE.toml",
                       help="the built-in emulator's rig profile (default: "
                            "hil/profiles/default.toml)")
    p.add_argument("--duration", type=number_type(5.0, 600.0), default=DEFAULT_DURATION_S,
                   metavar="S", help="length of the excitation, s")
    p.add_argument("--seed", type=count_type(0, 2**63 - 1), default=None, metavar="N",
                   help="the built-in emulator's noise seed (default: the profile's)")
    p.add_argument("--key-file", type=Path, default=None, metavar="F",
                   help="shared key authenticating every datagram; required off loopback")
    add_cluster_options(p)
    p.add_argument("--serial", action="store_true",
                   help="run the calibration's twin in this process instead of on Dask")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    console = Console(args)
    if not args.serial:
        warn_cluster_options(args, console)
    if args.rig is not None and args.seed is not None:
        raise ArgumentError("--seed", f"is the built-in emulator's; the rig at {args.rig} has "
                            f"its own noise")
    configuration = load_checked(args, console)
    out = OutputDir(args.out)
    try:
        with stop_on_sigint() as stop:
            summary = commission(args, configuration, out.path, console, stop)
        summary["out"] = str(out.finish(summary))
    except BaseException:
        if not out.finished:
            out.discard()
        raise
    if args.json:
        console.emit_json(summary)
    else:
        print(format_summary(summary))
    if summary["status"] == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_OK if summary.get("check", {}).get("passed") else EXIT_CHECK_FAILED


def commission(args: argparse.Namespace, configuration, folder: Path, console: Console,
               stop) -> dict:
    """The three steps (see the description) into ``folder``; the report (with ``status``:
    where it stopped, everything computed kept)."""
    from twin.calibration.evaluate import residual_vector
    from twin.calibration.fit import fit
    from twin.calibration.session import finish, prepare_loaded, write_outputs
    from twin.studies.document import configuration_from_text
    def session(duration_s: float, reference=None) -> Session:
        extra = {"reference": reference} if reference is not None else {}
        return Session(rig=args.rig, duration_s=duration_s, profile=args.profile,
                       seed=args.seed, key_file=args.key_file, **extra)

    reference = commissioning_reference(configuration.linkage, args.duration)
    console.note(f"[1/3] excitation: {len(reference.times_s)} steps over "
                 f"{args.duration:g} s")
    (folder / "excitation").mkdir()
    frames: list[LoggedFrame] = []
    excitation = lockstep_session(configuration, session(args.duration, reference), console,
                                  stop, folder / "excitation", on_frame=_keep(frames))
    run_summary = {k: excitation.get(k) for k in ("status", "message", "twin_spec_sha256",
                                                  "emulator", "divergence_events",
                                                  "real_time")}
    if excitation["status"] != "completed":
        return {"status": excitation["status"], "message": excitation["message"],
                "excitation": run_summary}
    console.note("[2/3] calibration on the excitation's frames")
    prepared = prepare_loaded([_log("excitation", frames, configuration)], configuration,
                              DEFAULT_PARAMETERS)
    start = residual_vector(prepared.problem, np.zeros(len(prepared.problem.parameters)))
    with _evaluator(args, console, stop) as evaluate:
        result = fit(prepared.problem, evaluate, stop=stop, progress=console.note,
                     start_residuals=start)
    text, summary = finish(prepared, result, "twin commission")
    summary["excitation"] = run_summary
    files = write_outputs(folder, prepared, result, text, summary)
    summary["files"] = [f.name if f.parent == folder else f"figures/{f.name}" for f in files]
    if result.status != "completed":
        return summary
    console.note(f"[3/3] check: the calibrated twin beside the rig for {CHECK_DURATION_S:g} s")
    calibrated = configuration_from_text(text, str(Path(args.out) / "calibrated.toml"))
    (folder / "check").mkdir()
    frames = []
    checked = lockstep_session(calibrated, session(CHECK_DURATION_S), console, stop,
                               folder / "check", on_frame=_keep(frames))
    summary["check"] = check_summary(checked, configuration, calibrated,
                                     _log("check", frames, calibrated))
    if checked["status"] != "completed":
        summary["status"] = checked["status"]
    (folder / "report.json").write_text(dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _keep(frames: list[LoggedFrame]):
    """A run's ``on_frame`` that keeps each frame as its log holds it (the calibration and the
    check work on these, not on the log file, which a loaded machine's writer may cut short)."""
    from twin.logs.replay import LoggedFrame
    def keep(rec: FrameRecord) -> None:
        frames.append(LoggedFrame(rec.t_s, rec.frame.sequence, rec.sensed,
                                  rec.applied_torque_nm,
                                  FrameStatus.DRIVE_ENABLED in rec.frame.status,
                                  rec.reference_rad))
    return keep


def _log(name: str, frames: list[LoggedFrame], configuration) -> LoadedLog:
    """A run's kept frames as a calibration's log (a rig's frame: the torque of the tick that
    ended at it)."""
    from twin.calibration.logs import LoadedLog
    return LoadedLog(f"{name}/run.mcap", tuple(frames), configuration,
                     configuration.sampling_time_s, 1)


def check_summary(checked: dict, base, calibrated, log: LoadedLog) -> dict:
    """The check run's residuals on the base and the calibrated spec (the same frames, rerun),
    its events and the verdict."""
    from twin.calibration.session import lockstep_residuals
    before = lockstep_residuals([log], base)
    after = lockstep_residuals([log], calibrated)
    events = checked["divergence_events"]
    passed, reasons = verdict(before, after, events)
    if checked["status"] != "completed":
        reasons.insert(0, f"the check run {checked['status']} after {checked['duration_s']:.2f} "
                          f"s" + (f": {checked['message']}" if checked["message"] else ""))
    return {"status": checked["status"], "message": checked["message"],
            "duration_s": checked["duration_s"],
            "before": before, "after": after, "events": events,
            "twin_spec_sha256": checked["twin_spec_sha256"],
            "rig_spec_sha256": checked["emulator"].get("rig_spec_sha256"),
            "real_time": checked.get("real_time"),
            "passed": passed and checked["status"] == "completed", "reasons": reasons}


@contextlib.contextmanager
def _evaluator(args, console: Console, stop):
    from twin.calibration.fit import dask_evaluator, serial_evaluator
    from twin.studies.runner import study_client
    if args.serial:
        yield serial_evaluator()
        return
    with study_client(args.scheduler, args.workers) as client:
        console.note(f"twin runs on Dask, scheduler {client.scheduler_info()['address']}")
        yield dask_evaluator(client, stop)


def format_summary(s: dict) -> str:
    """The human report: the calibration's table, the check's residuals, the verdict."""
    from twin.calibration.report import report_table
    lines = []
    if "parameters" in s:
        lines.append(report_table(s))
    check = s.get("check")
    if check is None:
        lines.append(f"commissioning {s['status']}: {s.get('message') or 'no check run'}")
        return "\n".join(lines)
    lines.append(f"check: the twin beside the rig for {check['duration_s']:.1f} s, residual "
                 f"RMS on the same frames")
    lines.append(f"  {'':<16}{'base spec':>12}{'calibrated':>12}")
    for key in RESIDUAL_KEYS + ("torque_disturbance_nm",):
        b, a = check["before"][key], check["after"][key]
        lines.append(f"  {key:<16}{b:>12.4g}{a:>12.4g}" + (
            f"  ({100 * (a / b - 1):+.0f} %)" if math.isfinite(a / b) else ""))
    lines.append(f"  events: {len(check['events']) or 'none'}")
    lines.append("verdict: " + ("passed" if check["passed"] else
                                "FAILED -- " + "; ".join(check["reasons"])))
    lines.append(f"calibrated spec, report, figures and both runs in {s.get('out', '-')}")
    return "\n".join(lines)
