"""``twin run``: the twin in lockstep with a rig (or the built-in emulator), divergence flagged."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

from hil.adapter import RigAdapter
from hil.endpoints import load_key, parse_rig_url
from hil.faults import parse_faults
from hil.link import RigLink
from hil.rig_profile import DEFAULT_PROFILE_PATH
from model_builder.errors import ArgumentError
from twin.cli.checks import load_checked
from twin.cli.common import (Console, HelpFormatter, add_common, exit_code, number_type,
                             stop_on_sigint)
from twin.loop.configuration import Configuration
from twin.lockstep.emulator_process import EmulatorProcess
from twin.logs.process import LockstepLog
from twin.loop.outputs import OutputDir, write_dict_rows
from twin.lockstep.rig_run import FRAME_COLUMNS, RigRun, run_lockstep
from twin.view.feed import ViewFeed
from validation.lockstep_report import compute_ms, residual_rms, step_features_of, step_table

DEFAULT_DURATION_S = 10.0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "run", formatter_class=HelpFormatter,
        help="the twin in lockstep with a rig or the built-in emulator; divergence flagged",
        description="The paper's controller drives the rig at 500 Hz over UDP (control mode) "
                    "or the rig runs its own (observe mode); the ERLS twin runs beside it as an "
                    "observer on the torque the rig applied, and the divergence monitor flags "
                    "where and why rig and twin part ways. Reference: +45 deg at 0.1 s, then "
                    "back and forth every 2 s. Without --rig the built-in emulator (the Exudyn "
                    "model of the rig, a separate process on 127.0.0.1) is started and stopped "
                    "with the run.\n\nWith --out DIR writes DIR/frames.csv (one row per frame: "
                    "rig, twin, residuals), DIR/run.mcap (every frame, prediction, residual, "
                    "command and event; Foxglove opens it), DIR/events.json and "
                    "DIR/summary.json.")
    add_common(p, model=False, out="directory for run.mcap, frames.csv, events.json and "
                                    "summary.json (default: write nothing)")
    p.add_argument("--rig", default=None, metavar="udp://HOST:PORT",
                   help="the rig's address (default: start the built-in emulator)")
    p.add_argument("--mode", choices=("control", "observe"), default="control",
                   help="control: this host runs the controller; observe: the rig runs its own")
    p.add_argument("--duration", type=number_type(0.0, 86400.0, lo_open=True),
                   default=DEFAULT_DURATION_S, metavar="S", help="rig time to run, s")
    p.add_argument("--fault", action="append", default=[], metavar="TEXT",
                   help="a fault for the emulator, e.g. follower-stiffness=-10%%@5 (repeatable)")
    p.add_argument("--profile", type=Path, default=None, metavar="FILE.toml",
                   help="the emulator's rig profile (default: hil/profiles/default.toml)")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="the emulator's noise and packet-loss seed (default: the profile's)")
    p.add_argument("--view", action="store_true",
                   help="show the linkage live in meshcat (a browser page on 127.0.0.1)")
    p.add_argument("--html", type=Path, default=None, metavar="FILE",
                   help="write a self-contained meshcat animation of the run")
    p.add_argument("--key-file", type=Path, default=None, metavar="F",
                   help="shared key (a regular file of 32 bytes or 64 hex, mode 0600): every "
                        "session's datagrams authenticated with keys derived from it; required "
                        "off loopback")
    p.set_defaults(func=run)


@dataclass(frozen=True)
class Session:
    """What a lockstep session runs against and for how long (the options of ``twin run``)."""

    spec: Path
    rig: str | None = None
    mode: str = "control"
    duration_s: float = DEFAULT_DURATION_S
    faults: tuple[str, ...] = ()
    profile: Path | None = None
    seed: int | None = None
    key_file: Path | None = None
    view: bool = False
    html: Path | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Session:
        return cls(args.spec, args.rig, args.mode, args.duration, tuple(args.fault),
                   args.profile, args.seed, args.key_file, args.view, args.html)


def run(args: argparse.Namespace) -> int:
    console = Console(args)
    configuration = load_checked(args, console)
    out = OutputDir(args.out) if args.out is not None else None
    try:
        with stop_on_sigint() as stop:
            summary = lockstep_session(configuration, Session.from_args(args), console, stop,
                                       out.path if out is not None else None)
        if out is not None:
            summary["out"] = str(out.finish(summary))
    except BaseException:
        if out is not None and not out.finished:
            out.discard()
        raise
    if args.json:
        console.emit_json(summary)
    else:
        print(format_summary(summary))
    return exit_code(summary["status"])


def lockstep_session(configuration: Configuration, session: Session, console: Console, stop,
                     out_dir: Path | None = None) -> dict:
    """Run one lockstep session (starting the emulator unless a rig is given); its summary.

    With ``out_dir``: ``run.mcap``, ``frames.csv`` and ``events.json`` are written there.
    """
    key = load_key(session.key_file) if session.key_file is not None else None
    if session.rig is not None:
        rig = parse_rig_url(session.rig)
        if session.faults or session.profile or session.seed is not None:
            raise ArgumentError("--rig", "--fault, --profile and --seed are for the built-in "
                                f"emulator; the rig at {session.rig} has its own")
    else:
        parse_faults(list(session.faults))
    with contextlib.ExitStack() as stack:
        emulator = None
        if session.rig is None:
            console.note("starting the rig emulator (Exudyn, a separate process)")
            emulator = stack.enter_context(EmulatorProcess(
                session.spec, mode=session.mode, faults=session.faults,
                profile=session.profile, seed=session.seed, key_file=session.key_file,
                stop=stop))
            rig = parse_rig_url(emulator.url)
        link = stack.enter_context(RigLink(rig, key=key))
        logger = (stack.enter_context(LockstepLog(out_dir / "run.mcap", configuration,
                                                  profile_text=_profile_text(session)))
                  if out_dir is not None else None)
        feed = (stack.enter_context(ViewFeed(configuration.linkage, configuration.observer.mesh,
                                             live=session.view, html=session.html))
                if session.view or session.html else None)

        def sink(rec) -> None:
            if logger is not None:
                logger.lockstep_frame(rec)
            if feed is not None:
                feed.update(rec.t_s, rec.twin.plant, rec.sensed.alpha_rad)

        def on_event(event) -> None:
            console.note(f"event: {event.summary}")
            if logger is not None:
                logger.event(event)
            if feed is not None:
                feed.event(event.t)

        adapter = RigAdapter(link, configuration.signals, mode=session.mode,
                             tick_s=configuration.sampling_time_s)
        console.note(f"{session.mode} mode with {rig.url} for {session.duration_s:g} s")
        result = run_lockstep(configuration, adapter, duration_s=session.duration_s,
                              sink=sink if logger or feed else None, on_event=on_event,
                              stop=stop, progress=lambda t: console.note(f"  t = {t:.0f} s"))
        timing, counters = adapter.timing, link.counters
        if emulator is not None:
            emulator.stop()
        if feed is not None and session.html is not None:
            console.note(f"wrote {feed.close()}")
        summary = lockstep_summary(configuration, result, timing, counters,
                                   emulator.summary if emulator else {}, adapter.first_sequence)
        if logger is not None:
            logger.close()
            summary["log"] = {"dropped": logger.dropped, "failure": logger.failure}
            if logger.failure or logger.dropped:
                console.warn(f"the log missed {logger.dropped} messages"
                             + (f": {logger.failure}" if logger.failure else ""))
    if out_dir is not None and len(result.rows):
        write_dict_rows(out_dir / "frames.csv",
                        [dict(zip(FRAME_COLUMNS, row)) for row in result.rows])
        (out_dir / "events.json").write_text(json.dumps(summary["divergence_events"], indent=1))
    return summary


def _profile_text(session: Session) -> str:
    """The rig profile the emulator runs on (its text, for the log's metadata)."""
    if session.rig is not None:
        return ""
    return Path(session.profile or DEFAULT_PROFILE_PATH).read_text(encoding="utf-8")


def lockstep_summary(configuration: Configuration, result: RigRun, timing, counters,
                     emulator: dict, first_sequence: int = 0) -> dict:
    """The ``twin run --json`` object; ``first_sequence`` is the rig's number of the frame the
    run's time starts at."""
    n_detrend = configuration.controller.n_detrend_samples
    learn_s = result.monitor.settings.learn_s if result.monitor else 1.0
    frames = {"received": counters.received, "dropped": dict(counters.dropped),
              "n_dropped": counters.n_dropped, "gaps": counters.gaps,
              "missing": counters.missing, "superseded": counters.superseded,
              "late": timing.late_commands,
              "first_sequence": first_sequence}
    return {
        "status": result.status, "message": result.message, "mode": result.mode,
        "duration_s": float(result.rows[-1, 0]) if len(result.rows) else 0.0,
        "divergence_events": [e.as_dict() for e in result.events],
        "frames": frames,
        "tick_compute_ms": compute_ms(result, (timing.compute_p50_us, timing.compute_p99_us)),
        "late_commands": timing.late_commands,
        "commands_sent": timing.n_commands,
        "commands_not_applied": timing.commands_not_applied,
        "residual_rms": residual_rms(result, learn_s),
        "rig_step": step_features_of(result, "rig", n_detrend),
        "twin_step": step_features_of(result, "twin", n_detrend),
        "rig_events": [vars(e) for e in result.rig_events],
        "accommodations": result.accommodations,
        "learned": _learned(result),
        "emulator": emulator,
    }


def _learned(result: RigRun) -> dict:
    if result.monitor is None:
        return {}
    learned = result.monitor.learned
    return {"noise": dict(zip(("alpha_sectors", "c1_per_m", "c3_per_m", "torque_nm"),
                              map(float, learned.sigma))),
            "frequency_ratio": {k: list(v) for k, v in learned.frequency_ratio.items()}}


def format_summary(s: dict) -> str:
    """The human report of a lockstep run."""
    lines = [f"lockstep run ({s['mode']} mode): {s['status']} after {s['duration_s']:.2f} s"
             + (f" -- {s['message']}" if s["message"] else "")]
    lines.append(step_table(s["rig_step"], s["twin_step"]))
    r = s["residual_rms"]
    lines.append(f"residual RMS: alpha {r['alpha_sectors']:.3g} sectors, C1 {r['c1_per_m']:.3g}"
                 f" 1/m, C3 {r['c3_per_m']:.3g} 1/m, torque {r['torque_nm']:.3g} N m")
    f = s["frames"]
    dropped = ", ".join(f"{k} {v}" for k, v in f["dropped"].items() if v) or "none"
    lines.append(f"frames: received {f['received']}, dropped {f['n_dropped']} ({dropped}), "
                 f"missing {f['missing']}, superseded {f['superseded']} (the host was late: "
                 f"a newer frame was waiting), late commands {s['late_commands']}")
    c = s["tick_compute_ms"]
    lines.append(f"tick compute (twin + monitor + log/view): p50 {c['p50']:.3f} ms, p99 {c['p99']:.3f} ms; "
                 f"frame to command: p50 {_ms(c['host_command_p50'])}, "
                 f"p99 {_ms(c['host_command_p99'])}")
    events = s["divergence_events"]
    lines.append(f"divergence events: {len(events) or 'none'}")
    for e in events:
        size = ", ".join(f"{k} {v:.4g}" for k, v in e["estimate"].items())
        lines.append(f"  t = {e['t']:7.3f} s  {e['channel']:<6} {e['kind']:<11} "
                     f"{e['magnitude']:+.4g}  {e['cause']} ({e['where']}"
                     f"{', ' + size if size else ''})")
    for e in s["rig_events"]:
        lines.append(f"  rig: {e['kind']} at {e['rig_t_s']:.3f} s {e['message']}")
    return "\n".join(lines)


def _ms(value: float) -> str:
    return f"{value:.3f} ms" if math.isfinite(value) else "-"
