"""``twin rig-emulator``: the prototype played by Exudyn on UDP, for ``twin run`` and the tests.

The emulated rig (:class:`hil.emulated_rig.EmulatedRig`: Exudyn plant, drive, brake, friction,
gauges, faults) behind the rig wire protocol (docs/protocol.md, section 10), paced by the wall
clock at the rig's 500 Hz.  The rig is described completely by its profile (its base spec and
its differences, :mod:`hil.rig_profile`); no host spec enters.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from hil.endpoints import check_endpoint, load_key, parse_rig_url
from hil.faults import parse_faults
from model_builder.errors import ArgumentError
from model_builder.spec_text import text_sha256
from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_OK, Console, HelpFormatter, add_common,
                             count_type, number_type)

if TYPE_CHECKING:
    from hil.emulator import EmulatorSummary
    from hil.rig_profile import RigProfile

PARENT_POLL_S = 0.1
"""How often the emulator checks that its parent process is still there (s)."""
MAX_DURATION_S = 1e6

DESCRIPTION = """\
The prototype of [Trevisani 2003] played by its Exudyn model (never the ERLS) behind the rig wire
protocol, paced by the wall clock at 500 Hz: one frame per 2 ms tick to the host that opened the
session (the handshake of docs/protocol.md section 5; another host is refused 'busy' while that
one is heard within 0.5 s); a command answered within 1 ms acts on its tick, a later one
(counted late) on the next.  The rig's clock starts when the first host opens a
session: rig time, --duration and fault times count from there.

The rig is its profile (--profile): its base linkage spec (the profile's base_spec, the built-in
spec when it names none; its [controller] and [signals] tables are the rig's controller and
cards) and its differences from it.  There is no --spec: a host's spec is its twin's model, not
the rig.  The summary names the profile and the rig_spec_sha256 of the spec the rig played (the
base spec's text with the profile's changes).

stdout: one line 'ready udp://IP:PORT' once bound (start it with --port 0 and read the port),
then, with --json, the summary as one JSON object on one line; without --json the summary goes
to stderr.  The run ends after --duration of rig time, on SIGINT or SIGTERM, or when its parent
process exits (its parent pid is polled every 0.1 s); each is a clean stop: exit status 0.  Exit
status 1: the plant failed; 2: bad input.

Modes: control (the rig obeys the host's DAC codes) and observe (the rig runs the paper's
controller itself on the reference: +45 deg at 0.1 s, then back and forth every 2 s; the frames
carry the reference in encoder sectors and the rig's own DAC codes).

Faults (--fault, repeatable or comma-separated; times in s of rig time, from the session's start): the physical faults of
hil/faults.py act in the plant; network faults act on the frames sent: packet-loss=P%,
delay=D ms|s, silence[=D ms|s]@T (no frame for D, default 0.5 s; commands still received)."""


def add_parser(sub) -> None:
    p = sub.add_parser("rig-emulator", formatter_class=HelpFormatter,
                       help="the prototype played by Exudyn on UDP, a rig for `twin run`",
                       description=DESCRIPTION)
    add_common(p, model=False, spec=False)
    p.add_argument("--spec", default=None, help=argparse.SUPPRESS)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--port", type=count_type(0, 65535), default=0, metavar="P",
                       help="UDP port on 127.0.0.1 (0: any free port, printed on the ready line)")
    where.add_argument("--bind", default=None, metavar="udp://IP:PORT",
                       help="another address to listen on; outside loopback needs --key-file")
    p.add_argument("--mode", choices=("control", "observe"), default="control",
                   help="control: obey the host's codes; observe: run the paper's controller")
    p.add_argument("--profile", type=Path, default=None, metavar="FILE.toml",
                   help="rig profile: its base spec, its differences from it, mesh, step "
                        "(default: hil/profiles/default.toml)")
    p.add_argument("--fault", action="append", default=[], metavar="TEXT",
                   help="a fault to inject, e.g. follower-stiffness=-10%%@1.5, packet-loss=5%%, "
                        "delay=3ms, silence=0.3s@2 (repeatable)")
    p.add_argument("--seed", type=count_type(0, 2**63 - 1), default=None, metavar="N",
                   help="seed of the gauge noise and the packet losses (default: the profile's)")
    p.add_argument("--duration", type=number_type(0.0, MAX_DURATION_S, lo_open=True),
                   default=None, metavar="S", help="stop after this much rig time, s "
                   "(default: run until SIGINT, SIGTERM or the parent exits)")
    p.add_argument("--key-file", type=Path, default=None, metavar="FILE",
                   help="32-byte key shared with the host (a regular file, mode 0600): every "
                        "datagram authenticated with keys derived from it per session")
    p.set_defaults(func=run)


class ProcessLife:
    """The process's reasons to stop, polled by the emulator every tick.

    SIGINT and SIGTERM (handlers installed for the block, the previous ones restored after)
    and the parent's exit, seen as a change of ``os.getppid()`` (the orphan is re-parented),
    polled every ``poll_s``.  Calling it returns the reason (``"SIGINT"``, ``"SIGTERM"``,
    ``"parent-exited"``) or None.
    """

    def __init__(self, poll_s: float = PARENT_POLL_S) -> None:
        self.poll_s = poll_s
        self._reason: str | None = None
        self._parent = os.getppid()
        self._next_poll_s = time.perf_counter() + poll_s
        self._previous: dict[int, object] = {}

    def __enter__(self) -> ProcessLife:
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc_info: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _handle(self, signum: int, frame: object) -> None:
        self._reason = self._reason or signal.Signals(signum).name

    def __call__(self) -> str | None:
        if self._reason is None and time.perf_counter() >= self._next_poll_s:
            self._next_poll_s = time.perf_counter() + self.poll_s
            if os.getppid() != self._parent:
                self._reason = "parent-exited"
        return self._reason


def run(args: argparse.Namespace) -> NoReturn:
    console = Console(args)
    if args.spec is not None:
        raise ArgumentError("--spec", "the emulated rig is described by its profile (its "
                            "base_spec and its differences), not by a host's spec: give "
                            "--profile FILE (a profile's base_spec names its linkage spec)")
    faults = parse_faults(args.fault)
    key = load_key(args.key_file) if args.key_file is not None else None
    argument = "--bind" if args.bind is not None else "--port"
    bind = parse_rig_url(args.bind or f"udp://127.0.0.1:{args.port}", argument=argument)
    check_endpoint(bind, key, purpose="bind", argument=argument)
    # The engines, once the arguments are known good (a refusal costs no engine's import).
    from hil.emulated_rig import EmulatedRig, OnboardController
    from hil.emulator import RigEmulator
    from hil.rig_profile import load_rig_profile
    from twin.loop.configuration import load_configuration
    from twin.loop.experiments import LOCKSTEP_REFERENCE, PAPER_STEP
    with ProcessLife() as life:
        profile = load_rig_profile(args.profile)
        configuration = load_configuration(profile.base_spec)
        identity = rig_identity(profile)
        step = PAPER_STEP.reference()
        onboard = (OnboardController(configuration.linkage, configuration.controller,
                                     configuration.signals,
                                     LOCKSTEP_REFERENCE)
                   if args.mode == "observe" else None)
        rig = EmulatedRig(configuration.linkage, profile, configuration.signals, faults=faults,
                          seed=args.seed, onboard=onboard)
        with RigEmulator(rig, bind=bind, key=key, seed=args.seed,
                         alpha0_rad=step.initial_rad) as emulator:
            print(f"ready {emulator.local.url}", flush=True)
            console.note(f"rig emulator ({args.mode} mode, profile {profile.name} on base spec "
                         f"{profile.linkage}, rig spec sha256 {identity['rig_spec_sha256'][:12]}, "
                         f"mesh {','.join(map(str, profile.mesh))}) on {emulator.local.url}")
            summary = emulator.run(duration_s=args.duration, stop=life)
    _report(summary, identity, args.json, console)
    if summary.status != "completed":
        console.warn(f"the plant failed: {summary.message}")
        _leave(EXIT_CHECK_FAILED)
    _leave(EXIT_OK)


def _leave(code: int) -> NoReturn:
    """End the process now, its output flushed, without the interpreter's teardown.

    The emulator is a leaf process (no children, nothing registered to run at exit) that must
    be gone within 1 s of a stop; tearing down its modules (numba, Exudyn, scipy) took 0.55-0.95 s
    after ``run`` had returned 22-47 ms after a SIGTERM (measured), over 1.6 s on a loaded
    machine.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, ValueError):
            pass
    os._exit(code)


def rig_identity(profile: RigProfile) -> dict:
    """Which rig this is: the profile (name, file), its base spec, and the SHA-256 of the rig's
    spec text (:func:`hil.rig_profile.rig_spec_text`)."""
    from hil.rig_profile import rig_spec_text
    return {"profile": profile.name, "profile_file": str(profile.source),
            "base_spec": str(profile.base_spec),
            "rig_spec_sha256": text_sha256(rig_spec_text(profile))}


def _report(summary: EmulatorSummary, identity: dict, as_json: bool, console: Console) -> None:
    """The summary (with the rig's ``identity``) on stdout (JSON) or stderr; nothing if its
    reader is gone (a parent that exited with the pipe: stdout then goes to /dev/null, so the
    exit does not fail on it)."""
    try:
        if as_json:
            console.emit_json({**summary.as_dict(), **identity})
        else:
            print(format_summary(summary), file=sys.stderr, flush=True)
            print(f"  rig: profile {identity['profile']} ({identity['profile_file']}), base "
                  f"spec {identity['base_spec']}, rig spec sha256 "
                  f"{identity['rig_spec_sha256']}", file=sys.stderr, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.dup2(devnull, sys.stderr.fileno())
        os.close(devnull)


def format_summary(summary: EmulatorSummary) -> str:
    """The human summary of a run (for stderr)."""
    s = summary
    c, f, ms = s.commands, s.frames, s.compute_ms
    rejected = ", ".join(f"{reason} {n}" for reason, n in c["rejected"].items() if n) or "none"
    lines = [
        f"rig emulator on {s.url} ({s.mode} mode): {s.status}, stopped by {s.stopped_by} at "
        f"{s.rig_time_s:.3f} s of rig time",
        f"  ticks {s.ticks}, overruns {s.overruns}, clock slips {s.slips} "
        f"({s.slipped_s * 1e3:.1f} ms); compute "
        f"(rig.tick + send) p50 {ms['p50']:.3f} ms, p99 {ms['p99']:.3f} ms, max "
        f"{ms['max']:.3f} ms over {ms['n']} ticks",
        f"  frames sent {f['sent']}, silenced {f['silenced']}, "
        f"lost {f['lost']}, delayed {f['delayed']}, send errors {f['send_errors']}",
        f"  commands: {c['datagrams']} datagrams, {c['accepted']} accepted (on time "
        f"{c['on_time']}, late {c['late']}), {c['challenges']} hellos challenged; "
        f"rejected: {rejected}",
    ]
    if c["last_rejected"]:
        lines.append(f"  last refused: {c['last_rejected']}")
    for session in s.sessions:
        lines.append(f"  host {session['peer']} from {session['t_s']:.3f} s (session "
                     f"{session['session']:#010x})"
                     + (" (restarted)" if session["restart"] else ""))
    for fault in s.faults:
        acted = fault["acted_s"]
        lines.append(f"  fault {fault['fault']}: "
                     + (f"acted from {acted:.3f} s" if acted is not None else "did not act")
                     + (f" to {fault['until_s']:.3f} s" if "until_s" in fault else ""))
    if not math.isnan(ms["p99"]) and ms["p99"] > 1.0:
        lines.append("  note: compute p99 above 1 ms leaves less than the 1 ms command window")
    return "\n".join(lines)
