"""``twin run``: the twin in lockstep with a rig (or the built-in emulator), divergence flagged."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from hil.endpoints import load_key, parse_rig_url
from hil.faults import FaultPlan, parse_faults
from hil.link import RigLink
from model_builder.engines import OBSERVER_MODELS
from model_builder.errors import ArgumentError
from model_builder.spec_text import text_sha256
from twin.cli.checks import load_checked
from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_OK, Console, HelpFormatter, add_common,
                             compile_estimate, exit_code, number_type, output_dir,
                             stop_on_sigint)
from twin.cli.live import add_foxglove_option, live_endpoint
from twin.lockstep.emulator_process import EmulatorProcess
from twin.logs.endpoint import Endpoint
from twin.loop.outputs import check_output_file, write_dict_rows

if TYPE_CHECKING:
    from hil.adapter import RigEvent
    from twin.lockstep.rig_run import FrameRecord, RigRun
    from twin.loop.configuration import Configuration

DEFAULT_DURATION_S = 10.0
PREPARE_NOTICE_S = 5.0
"""A compile (or cache load) of the host's code that takes longer than this is reported (s)."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "run", formatter_class=HelpFormatter,
        help="the twin in lockstep with a rig or the built-in emulator; divergence flagged",
        description="The paper's controller drives the rig at 500 Hz over UDP (control mode) "
                    "or the rig runs its own (observe mode); the ERLS twin (--model) runs beside "
                    "it as an observer on the torque the rig applied, and the divergence "
                    "monitor flags "
                    "where and why rig and twin part ways. Reference: +45 deg at 0.1 s, then "
                    "back and forth every 2 s. Without --rig the built-in emulator (the Exudyn "
                    "model of the rig, a separate process on 127.0.0.1) is started and stopped "
                    "with the run: it plays the rig of its --profile (the profile's base spec "
                    "and its differences); --spec is the twin's model (and the host "
                    "controller's) and never changes the rig. The report names both, with "
                    "the SHA-256 of each one's spec text (twin_spec_sha256, "
                    "emulator.rig_spec_sha256).\n\nWith --out DIR writes DIR/frames.csv (one row per frame: "
                    "rig, twin, residuals), DIR/run.mcap (every frame, prediction, residual, "
                    "command and event; Foxglove opens it), DIR/events.json and "
                    "DIR/summary.json. The log is written by a process of its own; the run "
                    "waits for it at the end and accounts for every frame (summary.json's "
                    "\"log\": seen, logged, lost by reason): a log that lost any frame makes "
                    "the run exit 1 unless --allow-log-loss. The run ends with status "
                    "rig-lost (exit 1) when the rig is silent for [monitor] rig_lost_s.")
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
    p.add_argument("--model", choices=OBSERVER_MODELS, default=None,
                   help="the twin's engine: erls, or erls-modal (the modal ERLS twin) "
                        "(default: the spec's [monitor.observer] model, else erls)")
    p.add_argument("--key-file", type=Path, default=None, metavar="F",
                   help="shared key (a regular file of 32 bytes or 64 hex, mode 0600): every "
                        "session's datagrams authenticated with keys derived from it; required "
                        "off loopback")
    add_foxglove_option(p)
    p.add_argument("--allow-log-loss", action="store_true",
                   help="exit 0 even if the log lost frames (they are still counted in "
                        "summary.json and reported)")
    p.set_defaults(func=run)


@dataclass(frozen=True)
class Session:
    """What a lockstep session runs against, for how long and on which reference (the options of
    ``twin run``; the twin's spec is the configuration's; ``reference`` None: the paper's
    lockstep reference, :data:`twin.loop.experiments.LOCKSTEP_REFERENCE`)."""

    rig: str | None = None
    mode: str = "control"
    duration_s: float = DEFAULT_DURATION_S
    faults: tuple[str, ...] = ()
    profile: Path | None = None
    seed: int | None = None
    key_file: Path | None = None
    view: bool = False
    html: Path | None = None
    reference: Callable[[float], float] | None = None
    foxglove: Endpoint | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Session:
        """The session of ``twin run``'s options (``--foxglove``'s port checked free)."""
        return cls(args.rig, args.mode, args.duration, tuple(args.fault), args.profile,
                   args.seed, args.key_file, args.view, args.html,
                   foxglove=live_endpoint(args))


def run(args: argparse.Namespace) -> int:
    console = Console(args)
    session = Session.from_args(args)
    check_session(session)
    configuration = load_checked(args, console)
    if args.model is not None:
        configuration = replace(configuration,
                                observer=replace(configuration.observer, model=args.model))
    out = output_dir(args.out, console) if args.out is not None else None
    try:
        with stop_on_sigint() as stop:
            summary = lockstep_session(configuration, session, console, stop,
                                       out.path if out is not None else None)
        if out is not None:
            _finish(out, summary, console)
    except BaseException:
        if out is not None and not out.finished:
            out.discard()
        raise
    if args.json:
        console.emit_json(summary)
    else:
        print(format_summary(summary))
    code = exit_code(summary["status"])
    if code == EXIT_OK and not summary.get("log", {}).get("complete", True):
        return EXIT_OK if args.allow_log_loss else EXIT_CHECK_FAILED
    return code


def _finish(out, summary: dict, console: Console) -> None:
    """Rename the output folder into place; a failure keeps the partial folder and says so."""
    try:
        summary["out"] = str(out.finish(summary))
    except OSError as exc:
        _failed(summary, f"--out {out.destination}: cannot finish the folder ({exc.strerror}); "
                         f"everything written is in {out.path}")
        console.warn(summary["message"])


def check_session(session: Session) -> FaultPlan:
    """Refuse, before anything runs (or is imported: nothing here loads an engine), a key file
    that is not one, options that do not go together -- the emulator's options with ``--rig``,
    a fault after the run's end -- and an ``--html`` file that cannot be written."""
    if session.key_file is not None:
        load_key(session.key_file)
    if session.rig is not None:
        parse_rig_url(session.rig)
        if session.faults or session.profile or session.seed is not None:
            raise ArgumentError("--rig", "--fault, --profile and --seed are for the built-in "
                                f"emulator; the rig at {session.rig} has its own")
    plan = parse_faults(list(session.faults))
    for fault in (*plan.physical, plan.packet_loss, plan.delay, plan.silence):
        if fault is not None and fault.at_s >= session.duration_s:
            raise ArgumentError("--fault", f"{fault.text}: it would act at {fault.at_s:g} s, "
                                f"not before the run ends (--duration {session.duration_s:g} s)")
    if session.html is not None:
        check_output_file(session.html, "--html")
    return plan


def prepare(configuration: Configuration, console: Console) -> None:
    """Compile (or load) the host's machine code before any process or clock starts: the
    product path and the lockstep twin; a wait of more than a few seconds is announced."""
    from twin.lockstep.rig_run import LockstepWatch
    from twin.loop.experiments import warm_up
    started = time.monotonic()
    warm_up(configuration)
    LockstepWatch(configuration)
    took_s = time.monotonic() - started
    if took_s > PREPARE_NOTICE_S:
        console.note(f"compiled the host's machine code in {took_s:.1f} s ({compile_estimate()} "
                     f"when nothing is cached)")


def lockstep_session(configuration: Configuration, session: Session, console: Console, stop,
                     out_dir: Path | None = None,
                     on_frame: Callable[[FrameRecord], None] | None = None) -> dict:
    """Run one lockstep session (starting the emulator unless a rig is given); its summary.

    With ``out_dir``: ``run.mcap``, ``frames.csv`` and ``events.json`` are written there;
    ``on_frame`` gets every frame's record as it is made (it must not block); with
    ``session.foxglove`` the log's messages are streamed live (from the log's process).  What
    happened to the run (the rig's silences and resumptions, the drive's trips, the rig lost, a
    machine too busy for real time) is said on stderr, one warning line each, logged on
    ``/twin/events`` and listed in the summary's ``warnings``.  A file that cannot be written at
    the end is named in ``failures`` (status ``failed``); everything else is kept.
    """
    from hil.adapter import RigAdapter
    from twin.lockstep.rig_run import FRAME_COLUMNS, run_lockstep
    from twin.logs.process import LockstepLog
    from twin.loop.experiments import LOCKSTEP_REFERENCE
    from twin.view.feed import ViewFeed
    check_session(session)
    key = load_key(session.key_file) if session.key_file is not None else None
    prepare(configuration, console)
    warnings: list[dict] = []
    failures: list[str] = []
    with contextlib.ExitStack() as stack:
        emulator = None
        if session.rig is None:
            console.note("starting the rig emulator (Exudyn, a separate process)")
            emulator = stack.enter_context(EmulatorProcess(
                mode=session.mode, faults=session.faults,
                profile=session.profile, seed=session.seed, key_file=session.key_file,
                stop=stop))
            rig = parse_rig_url(emulator.url)
        else:
            rig = parse_rig_url(session.rig)
        link = stack.enter_context(RigLink(rig, key=key, tick_s=configuration.sampling_time_s))
        logger = (stack.enter_context(LockstepLog(
            out_dir / "run.mcap" if out_dir is not None else None, configuration,
            profile_text=_profile_text(session), live=session.foxglove))
            if out_dir is not None or session.foxglove is not None else None)
        feed = (stack.enter_context(ViewFeed(configuration.linkage, configuration.observer.mesh,
                                             live=session.view, html=session.html))
                if session.view or session.html else None)

        def say(t_s: float, source: str, text: str) -> None:
            """One thing that happened: a warning line, a log entry, a summary entry."""
            console.warn(f"t = {t_s:.3f} s: {text}")
            warnings.append({"t_s": t_s, "source": source, "message": text})
            if logger is not None:
                logger.note(t_s, text, source=source)

        def sink(rec) -> None:
            if on_frame is not None:
                on_frame(rec)
            if logger is not None:
                logger.lockstep_frame(rec)
            if feed is not None:
                feed.update(rec.t_s, rec.twin.plant, rec.sensed.alpha_rad)

        def on_event(event) -> None:
            console.note(f"event: {event.summary}")
            if logger is not None:
                logger.event(event)
            if feed is not None:
                feed.event(event.t, event.summary)

        adapter = RigAdapter(link, configuration.signals, mode=session.mode,
                             tick_s=configuration.sampling_time_s,
                             on_event=lambda e: say(e.t_s, "rig link", rig_event_text(e)))
        console.note(f"{session.mode} mode with {rig.url} for {session.duration_s:g} s")
        result = run_lockstep(configuration, adapter, duration_s=session.duration_s,
                              reference=session.reference or LOCKSTEP_REFERENCE,
                              sink=sink if logger or feed or on_frame else None,
                              on_event=on_event,
                              stop=stop, progress=lambda t: console.note(f"  t = {t:.0f} s"))
        timing, counters = adapter.timing, link.counters
        if emulator is not None:
            emulator.stop()
        summary = lockstep_summary(configuration, result, timing, counters,
                                   emulator.summary if emulator else {}, adapter.first_sequence)
        summary["rig"] = rig.url
        summary["frames"]["before_start"] = adapter.before_start
        end_s = summary["duration_s"]
        if result.status == "rig-lost":
            say(end_s, "rig link", result.message)
        summary["real_time"] = real_time(summary, timing.n_commands, lambda source, text:
                                         say(end_s, source, text))
        if feed is not None and session.html is not None:
            try:
                console.note(f"wrote {feed.close()}")
            except OSError as exc:
                failures.append(f"--html {session.html}: {exc.strerror or exc}")
        if logger is not None and out_dir is None:      # the live stream alone: no file
            logger.close()
            summary["live"] = {"dropped": logger.dropped, "failure": logger.failure}
        elif logger is not None:
            closing = time.monotonic()
            account = logger.close(progress=lambda fraction, elapsed_s: console.note(
                f"  writing the log: {fraction:.0%} read after {elapsed_s:.0f} s"))
            summary["log"] = {**account.as_dict(), "failure": logger.failure,
                              "drain_s": time.monotonic() - closing}
            if not account.complete:
                console.warn(f"the log is incomplete: {account.text}"
                             + (f" ({logger.failure})" if logger.failure else ""))
    summary["warnings"] = warnings
    if out_dir is not None and len(result.rows):
        try:
            write_dict_rows(out_dir / "frames.csv",
                            [dict(zip(FRAME_COLUMNS, row)) for row in result.rows])
            (out_dir / "events.json").write_text(json.dumps(summary["divergence_events"],
                                                            indent=1))
        except OSError as exc:
            failures.append(f"{exc.filename}: {exc.strerror or exc}")
    if failures:
        summary["failures"] = failures
        _failed(summary, "could not write " + "; ".join(failures))
        console.warn(summary["message"])
    return summary


def real_time(summary: dict, commands_sent: int, say) -> dict:
    """Whether the run kept real time (:func:`~validation.lockstep_report.real_time_report`
    and the load average); each share beyond its bound, and a machine too busy, ``say``-d."""
    from validation.lockstep_report import real_time_report
    report = real_time_report(summary["frames"], commands_sent, summary["emulator"])
    report["load_average"] = list(os.getloadavg())
    for finding in report["findings"]:
        say("emulator" if finding["what"] in ("overruns", "slips") else "host",
            f"{finding['what'].replace('_', ' ')}: {finding['text']}")
    if report["too_busy"]:
        say("host", f"the machine was too busy for real time (load average "
            f"{report['load_average'][0]:.1f} on {os.cpu_count()} cores): the timing "
            f"figures of this run say more about the machine than about the rig or the twin")
    return report


def _failed(summary: dict, message: str) -> None:
    """Status ``failed`` with ``message`` (after the run's own message, if any)."""
    summary["status"] = "failed"
    summary["message"] = "; ".join(m for m in (summary.get("message"), message) if m)


def rig_event_text(event: RigEvent) -> str:
    """One line of a rig event, with the host's time beside the rig's."""
    return f"{event.kind} (host t = {event.host_t_s:.3f} s): {event.message}"


def _profile_text(session: Session) -> str:
    """The rig profile the emulator runs on (its text, for the log's metadata)."""
    from hil.rig_profile import DEFAULT_PROFILE_PATH
    if session.rig is not None:
        return ""
    return Path(session.profile or DEFAULT_PROFILE_PATH).read_text(encoding="utf-8")


def lockstep_summary(configuration: Configuration, result: RigRun, timing, counters,
                     emulator: dict, first_sequence: int = 0) -> dict:
    """The ``twin run --json`` object; ``first_sequence`` is the rig's number of the frame the
    run's time starts at."""
    from validation.lockstep_report import compute_ms, residual_rms, step_features_of
    n_detrend = configuration.controller.n_detrend_samples
    learn_s = result.monitor.settings.learn_s if result.monitor else 1.0
    frames = {"received": counters.received, "dropped": dict(counters.dropped),
              "n_dropped": counters.n_dropped, "gaps": counters.gaps,
              "missing": counters.missing, "superseded": counters.superseded,
              "late": timing.late_commands,
              "first_sequence": first_sequence}
    return {
        "status": result.status, "message": result.message, "mode": result.mode,
        "twin_model": configuration.observer.model,
        "rig_lost_after_s": result.rig_lost_after_s,
        "duration_s": float(result.rows[-1, 0]) if len(result.rows) else 0.0,
        "twin_spec": configuration.linkage.source,
        "twin_spec_sha256": text_sha256(configuration.text),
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
    from validation.lockstep_report import step_table
    lines = [f"lockstep run ({s['mode']} mode): {s['status']} after {s['duration_s']:.2f} s"
             + (f" -- {s['message']}" if s["message"] else ""), _identity_lines(s)]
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
        lines.append(f"  rig: {e['kind']} at {e['t_s']:.3f} s (host {e['host_t_s']:.3f} s) "
                     f"{e['message']}")
    if "log" in s:
        g = s["log"]
        lines.append(f"log: frames seen {g['seen']}, logged {g['logged']}, lost {g['lost']}"
                     + "".join(f", {n} {why}" for why, n in g["lost_by_reason"].items())
                     + ("" if g["complete"] else " -- INCOMPLETE")
                     + (f" ({g['failure']})" if g["failure"] else ""))
    if s["real_time"]["too_busy"]:
        lines.append("real time: the machine was too busy ("
                     + "; ".join(f["what"] for f in s["real_time"]["findings"]) + ")")
    return "\n".join(lines)


def _identity_lines(s: dict) -> str:
    """Which spec the twin ran and which rig it ran beside."""
    twin = f"twin: spec {s['twin_spec']} (sha256 {s['twin_spec_sha256'][:12]})"
    e = s["emulator"]
    if "rig_spec_sha256" not in e:
        return f"{twin}\nrig: {s.get('rig', '-')} (a rig of its own: it reports no spec)"
    same = (" -- the twin's spec is the rig's" if e["rig_spec_sha256"] == s["twin_spec_sha256"]
            else "")
    return (f"{twin}\nrig: the built-in emulator, profile {e['profile']} "
            f"({e['profile_file']}) on base spec {e['base_spec']} (rig spec sha256 "
            f"{e['rig_spec_sha256'][:12]}){same}")


def _ms(value: float) -> str:
    return f"{value:.3f} ms" if math.isfinite(value) else "-"
