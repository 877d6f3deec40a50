"""``twin replay``: what a run's log holds, its twin rerun offline, its plots and animation."""

from __future__ import annotations

import argparse
import math
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

from model_builder.errors import ArgumentError
from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_OK, Console, HelpFormatter, exit_code,
                             stop_on_sigint)
from twin.logs.account import ACCOUNT_METADATA, FrameAccount
from twin.loop.outputs import check_output_file, partial_folders
from twin.logs.topics import EVENT_TOPIC, FRAME_TOPIC
from twin.view import MAX_RATE_HZ

if TYPE_CHECKING:
    from twin.logs.reader import RunLog

# Topics read back (the scene only to draw a log without a twin).
_TOPICS = (FRAME_TOPIC, "/plant/measurement", "/twin/prediction", "/twin/residual",
           "/controller/command", EVENT_TOPIC)
_LONG_TEXT = 200       # metadata values longer than this are summarised, not printed


def add_parser(sub) -> None:
    p = sub.add_parser(
        "replay", formatter_class=HelpFormatter,
        help="what a run's MCAP log holds; its twin rerun offline; plots and an animation",
        description="Reads DIR/run.mcap of any command (complete, or cut off by a killed run: "
                    "read up to where it ends, with a warning) and prints its duration, topics "
                    "(messages, rates, gaps, messages missing), frames lost on the wire, the "
                    "log's frame account (seen, logged, lost by reason), the logged "
                    "divergence events and notes, and the metadata. A folder that a killed run "
                    "never finished is found in its hidden partial folder (.DIR.partial-PID), "
                    "and said so.\n\n--rerun feeds the recorded "
                    "rig frames to a fresh lockstep twin and divergence monitor built from the "
                    "logged spec (or --spec, --monitor: how a lab re-examines a run with a "
                    "changed model or thresholds) and compares its events with the logged ones "
                    "(same channels and causes, times within one tick). --plot draws the main "
                    "channels over time with the events marked (cf. Figs. 5-14). --html writes "
                    "a self-contained meshcat animation: for a lockstep log the rerun twin's "
                    "deformed links with the rig's measured pose as a ghost; for a simulated "
                    "plant's log (twin step, twin simulate) the plant from the log's scene.")
    p.add_argument("log", type=Path, metavar="LOG.mcap",
                   help="the log (a folder means FOLDER/run.mcap)")
    p.add_argument("--rerun", action="store_true",
                   help="rerun the twin and its monitor over the recorded frames")
    p.add_argument("--spec", type=Path, default=None, metavar="FILE.toml",
                   help="rerun with this spec instead of the logged one (implies --rerun)")
    p.add_argument("--monitor", type=Path, default=None, metavar="FILE.toml",
                   help="rerun with this file's [monitor] table (implies --rerun)")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                   help="plot the channels over time, events marked")
    p.add_argument("--html", type=Path, default=None, metavar="FILE.html",
                   help=f"write a self-contained animation at {MAX_RATE_HZ:g} fps")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout and nothing else (progress off)")
    p.add_argument("--progress", action="store_true",
                   help="show progress on stderr even with --json")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from twin.logs.reader import read_log
    from twin.logs.replay import logged_configuration, logged_frames, sampling_time_s
    from validation.run_figures import EventMark, write_run_figure
    console = Console(args)
    path = log_path(args.log, console)
    for option, target in (("--plot", args.plot), ("--html", args.html)):
        if target is not None:
            check_output_file(target, option)
    log = read_log(path, topics=_TOPICS + (("/linkage/scene",) if args.html else ()))
    if log.truncated:
        console.warn(f"{log.note}; replaying what it holds")
    frames = logged_frames(log)
    summary = log_summary(log, frames, sampling_time_s(log))
    lockstep = bool(log.on("/twin/prediction"))
    own_configuration = args.spec is None and args.monitor is None
    wants_rerun = args.rerun or not own_configuration or (args.html is not None and lockstep)
    if wants_rerun and not frames:
        raise ArgumentError("--rerun" if args.rerun or not own_configuration else "--html",
                            f"{path} holds no rig frames (/rig/measurement) to rerun the twin "
                            f"on")
    configuration = (logged_configuration(log, args.spec, args.monitor)
                     if wants_rerun or args.html is not None else None)
    result = None
    if wants_rerun:
        result = _rerun(args, console, log, frames, configuration, summary,
                        animate=args.html is not None and lockstep)
    failures = []
    if args.plot is not None:
        marks = [EventMark(e["t"], _label(e), False) for e in summary["events"]]
        marks += [EventMark(e["t"], _label(e), True) for e in summary.get("rerun_events", [])]
        try:
            summary["plot"] = str(write_run_figure(log, marks, args.plot, _title(log, path)))
        except OSError as exc:
            failures.append(f"--plot {args.plot}: {exc.strerror or exc}")
    if args.html is not None:
        events = summary.get("rerun_events", summary["events"])
        try:
            summary["html"] = str(_write_html(log, configuration, result, args.html, lockstep,
                                              events))
        except OSError as exc:
            failures.append(f"--html {args.html}: {exc.strerror or exc}")
    summary["status"] = "completed" if result is None else result.status
    if failures:
        summary["status"], summary["failures"] = "failed", failures
        console.warn("could not write " + "; ".join(failures))
    if args.json:
        console.emit_json(summary)
    else:
        print(format_summary(summary))
    if summary["status"] == "failed":
        return EXIT_CHECK_FAILED
    if result is None:
        return EXIT_OK
    reproduced = summary["rerun_match"]["matched"] or not (own_configuration and lockstep)
    if result.status == "completed" and not reproduced:
        return EXIT_CHECK_FAILED
    return exit_code(result.status)


def log_path(given: Path, console: Console) -> Path:
    """The log a ``twin replay`` argument names: a file, a folder's ``run.mcap``, or -- for a
    folder a killed run never finished -- the ``run.mcap`` of its newest partial folder, said
    so on stderr.

    Raises
    ------
    ArgumentError
        Nothing to read there.
    """
    path = given / "run.mcap" if given.is_dir() else given
    if path.is_file():
        return path
    folder = given if given.suffix != ".mcap" else given.parent
    for partial, pid, running in partial_folders(folder):
        found = partial / "run.mcap"
        if found.is_file():
            state = (f"is still running (process {pid})" if running
                     else f"did not finish (process {pid} is gone)")
            spool = partial / "run.spool"
            console.warn(f"{folder} holds no run.mcap: the run that was to write it {state}; "
                         f"reading what it left in {found}"
                         + (f" (frames its log's process did not write are in {spool})"
                            if spool.is_dir() else ""))
            return found
    raise ArgumentError("LOG", f"no such file: {str(path)!r}")


def _rerun(args: argparse.Namespace, console: Console, log: RunLog, frames, configuration,
           summary: dict, *, animate: bool):
    """Rerun the twin over the frames; its report goes into ``summary``.  A rerun with the
    logged configuration that does not reproduce a lockstep log's events is warned about (and
    the command exits 1); with ``--spec`` or ``--monitor`` a difference is the finding."""
    from twin.logs.replay import match_events, rerun, residual_differences
    console.compiling_notice()
    with stop_on_sigint() as stop, console.bar(len(frames), "frame", "rerun") as bar:
        result = rerun(frames, configuration, animate_fps=MAX_RATE_HZ if animate else None,
                       stop=stop, progress=lambda n: bar.update(n - bar.n))
    match = match_events(summary["events"], result.events, configuration.sampling_time_s)
    summary["rerun"] = {
        "spec": str(args.spec) if args.spec else "logged",
        "monitor": str(args.monitor) if args.monitor else "from the spec",
        "status": result.status, "frames": result.n_frames, "wall_time_s": result.wall_time_s,
        "accommodations": list(result.accommodations),
        "residual_max_abs_difference": residual_differences(result, log)}
    summary["rerun_events"] = [e.as_dict() for e in result.events]
    summary["rerun_match"] = match.as_dict()
    if result.status == "interrupted":
        console.warn(f"interrupted after {result.n_frames} of {len(frames)} frames")
    elif (args.spec is None and args.monitor is None and log.on("/twin/prediction")
          and not match.matched):
        console.warn("the rerun with the logged configuration did not reproduce the logged "
                     "events")
    return result


def log_summary(log: RunLog, frames, tick_s: float) -> dict:
    """The ``twin replay --json`` object without the rerun: what the log holds."""
    from twin.logs.replay import frame_gaps, logged_events
    stamped = [s for s in log.summaries.values() if s.n_messages]
    duration = ((max(s.last_ns for s in stamped) - min(s.first_ns for s in stamped)) / 1e9
                if stamped else 0.0)
    topics = {s.topic: {"schema": s.schema_name, "count": s.n_messages, "rate_hz": s.rate_hz,
                        "median_period_s": s.median_period_s, "max_gap_s": s.max_gap_s,
                        "missing": s.n_missing} for s in log.summaries.values()}
    metadata = {name: {k: (v if len(v) <= _LONG_TEXT else f"<{len(v.splitlines())} lines>")
                       for k, v in record.items()} for name, record in log.metadata.items()}
    events, notes = logged_events(log)
    account = log.metadata.get(ACCOUNT_METADATA)
    return {"log": log.path, "duration_s": duration, "truncated": log.truncated,
            "note": log.note, "tick_s": tick_s, "topics": topics,
            "rig_frames": frame_gaps(frames),
            "frame_account": (FrameAccount.from_metadata(account).as_dict()
                              if account is not None else None),
            "events": events, "notes": notes, "metadata": metadata}


def _label(event: dict) -> str:
    return f"{event['channel']} {event['kind']} ({event['cause']})"


def _title(log: RunLog, path: Path) -> str:
    command = log.metadata.get("run", {}).get("command_line", "")
    words = command.split()
    return f"{path} -- twin {words[1]}" if len(words) > 1 else str(path)


def _write_html(log: RunLog, configuration, result, target: Path, lockstep: bool,
                events: list[dict]) -> Path:
    """The animation: the rerun twin, the rig's ghost and the ``events`` on the timeline, or
    the simulated plant (see :func:`twin.logs.replay.plant_frames`)."""
    from twin.logs.replay import plant_frames
    from twin.view.export import export_html
    from twin.view.scene import layout_for
    from twin.view.timeline import PLANT_LABEL, TWIN_LABEL, Legend, Marker
    if lockstep:
        solid, ghost = list(result.twin_frames), list(result.rig_frames)
    else:
        solid, ghost = plant_frames(log, configuration.linkage.geometry, MAX_RATE_HZ), None
    if not solid:
        raise ArgumentError("--html", f"{log.path}: no frame was drawn")
    spec = configuration.linkage
    layout = layout_for(spec.geometry, spec.alpha_range_rad)
    legend = Legend(layout.magnification, TWIN_LABEL if lockstep else PLANT_LABEL,
                    colour_bar=lockstep)
    markers = [Marker(e["rig_t_s"], _label(e)) for e in events if math.isfinite(e["rig_t_s"])]
    return export_html(solid, target, layout, rig_frames=ghost or None, fps=MAX_RATE_HZ,
                       legend=legend, markers=markers)


def _fmt(value, spec: str, unit: str = "") -> str:
    """``value`` formatted, or ``-`` in the same width for None / NaN."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        width = "".join(c for c in spec.split(".")[0] if c.isdigit())
        return f"{'-':>{width or 1}}"
    return f"{value:{spec}}{unit}"


def format_summary(s: dict) -> str:
    """The human report of ``twin replay``."""
    note = s["note"].removeprefix(f"{s['log']}: ")
    lines = [f"log {s['log']}: {s['duration_s']:.3f} s, "
             + (f"CUT OFF ({note})" if s["truncated"] else "complete")]
    run_meta = s["metadata"].get("run", {})
    if run_meta:
        start = run_meta.get("start_ns")
        when = (datetime.fromtimestamp(int(start) / 1e9, timezone.utc)
                .strftime("%Y-%m-%d %H:%M:%S UTC") if start else "-")
        lines.append(f"run: {run_meta.get('command_line', '-')}")
        lines.append(f"     version {run_meta.get('version', '-')}, started {when}")
    spec = s["metadata"].get("spec", {})
    lines.append(f"spec: {spec.get('source', '-')} (its text in the log: "
                 f"{spec.get('text', 'none')})")
    lines.append(f"{'topic':<22}{'schema':<28}{'messages':>9}{'rate Hz':>10}"
                 f"{'largest gap s':>15}{'missing':>9}")
    for name, t in s["topics"].items():
        lines.append(f"{name:<22}{t['schema']:<28}{t['count']:>9}{_fmt(t['rate_hz'], '>10.2f')}"
                     f"{_fmt(t['max_gap_s'], '>15.4f')}{t['missing']:>9}")
    g = s["rig_frames"]
    if g["first"] is not None:
        lines.append(f"rig frames {g['first']}..{g['last']}: {g['missing']} lost on the wire "
                     f"(largest jump {g['largest_jump']} at "
                     f"{_fmt(g['largest_jump_at_s'], '.3f', ' s')})")
    a = s["frame_account"]
    if a is not None:
        account = FrameAccount(a["seen"], a["logged"], a["lost_by_reason"], a["ended"])
        lines.append(f"frame account: {account.text}"
                     + ("" if account.complete else " -- INCOMPLETE"))
    elif s["rig_frames"]["first"] is not None:
        lines.append(f"frame account: none in the log (its process did not close it); it "
                     f"holds {s['topics'][FRAME_TOPIC]['count']} frames")
    lines += _events("logged events", s["events"])
    lines.append(f"notes: {len(s['notes']) or 'none'}")
    lines += [f"  t = {_fmt(n['t'], '7.3f')} s  {n['source']}: {n['message']}" for n in s["notes"]]
    if "rerun" in s:
        r, m = s["rerun"], s["rerun_match"]
        lines.append(f"rerun ({r['status']}; spec {r['spec']}, monitor {r['monitor']}): "
                     f"{r['frames']} frames in {r['wall_time_s']:.2f} s")
        lines += _events("rerun events", s["rerun_events"])
        verdict = "match" if m["matched"] else "DIFFER"
        worst = max((abs(p["dt_s"]) for p in m["pairs"]), default=0.0)
        lines.append(f"rerun vs logged: {verdict} ({m['n_rerun']} rerun, {m['n_logged']} logged;"
                     f" largest time difference {worst * 1e3:.3f} ms, tolerance "
                     f"{m['tolerance_s'] * 1e3:.3f} ms)")
        d = r["residual_max_abs_difference"]
        lines.append(f"residuals, largest |rerun - logged|: alpha {_fmt(d['alpha_sectors'], '.3g')}"
                     f" sectors, C1 {_fmt(d['c1_per_m'], '.3g')}, C3 {_fmt(d['c3_per_m'], '.3g')}"
                     f" 1/m, torque {_fmt(d['torque_nm'], '.3g')} N m")
    for key in ("plot", "html"):
        if key in s:
            lines.append(f"wrote {s[key]}")
    return "\n".join(lines)


def _events(title: str, events: list[dict]) -> list[str]:
    lines = [f"{title}: {len(events) or 'none'}"]
    for e in events:
        lines.append(f"  t = {e['t']:7.3f} s  {e['channel']:<6} {e['kind']:<11} "
                     f"{e['magnitude']:+.4g}  {e['cause']} ({e['where']})")
    return lines
