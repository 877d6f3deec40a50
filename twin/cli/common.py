"""What every command shares: options, argument checks, progress, Ctrl-C, output, exit codes.

Exit codes (the same for every command):

* 0  the command did what it was asked and every check it makes passed;
* 1  it ran, but a check failed (``validate``, ``job``) or the run stopped early (a singular
  pose, a diverged solver); what was computed is kept and says so;
* 2  bad input (an argument, a spec field, a file): nothing was run;
* 130 interrupted by Ctrl-C; what was computed is kept and says so.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from model_builder.engines import ENGINES
from model_builder.errors import ArgumentError
from model_builder.link_mesh import MAX_ELEMENTS_PER_LINK, check_mesh
from model_builder.spec_text import DEFAULT_SPEC_PATH
from twin.loop.jsonio import dumps

if TYPE_CHECKING:
    from twin.loop.configuration import Configuration

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_CODES_HELP = ("exit status: 0 done and every check passed; 1 ran but a check failed or the "
                   "run stopped early (what was computed is kept); 2 bad input, nothing run; "
                   "130 interrupted by Ctrl-C (what was computed is kept)")


_REST_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`([^`]+)`")
_REST_LITERAL = re.compile(r"``([^`]+)``|(?<![\w`])`([^`]+)`(?![\w`])")
_REST_EMPHASIS = re.compile(r"\*\*([^*\n]+)\*\*"
                            r"|(?:^|(?<=[\s(]))\*([A-Za-z][^*\n]*?)\*(?=[\s.,;:)]|$)",
                            re.MULTILINE)


def _role_text(match: re.Match) -> str:
    """What Sphinx shows of a cross-reference: its title, or its target (``~``: the last name)."""
    body = match.group(1)
    title = re.fullmatch(r"(.+?)\s*<[^>]+>", body)
    if title:
        return title.group(1)
    return body[1:].rsplit(".", 1)[-1] if body.startswith("~") else body


def plain_text(text: str) -> str:
    """A docstring's reST inline markup as plain text, for a terminal.

    A cross-reference (``:func:`~a.b.c```) becomes what Sphinx shows of it (``c``), a literal
    (````x```` or ```x```) ``'x'``, emphasis (``**x**``, ``*x*``) its words.
    """
    text = _REST_ROLE.sub(_role_text, text)
    text = _REST_LITERAL.sub(lambda m: f"'{m.group(1) or m.group(2)}'", text)
    return _REST_EMPHASIS.sub(lambda m: m.group(1) or m.group(2), text)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Plain text, every default that says something, the descriptions' line breaks kept.

    Descriptions are often a module's docstring: their reST markup is shown as plain text
    (:func:`plain_text`).  A help text that states its default already, a flag (default off),
    an empty list and a None (the help says what happens without the option) get no
    "(default: ...)".
    """

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return super()._fill_text(plain_text(text), width, indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "default" in text or default is None or default is False or default == []:
            return plain_text(text)
        return plain_text(super()._get_help_string(action))


# --- argument types: checked at parse time, before any work -----------------------------------

def finite(text: str, *, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False
           ) -> float:
    """A finite float within [lo, hi] (``lo_open``: > lo), else an argparse error."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    if value < lo or (lo_open and value == lo) or value > hi:
        left = "(" if lo_open else "["
        raise argparse.ArgumentTypeError(f"expected a number in {left}{lo:g}, {hi:g}], "
                                         f"got {text!r}")
    return value


def number_type(lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False):
    def parse(text: str) -> float:
        return finite(text, lo=lo, hi=hi, lo_open=lo_open)
    parse.__name__ = "number"
    return parse


def count_type(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected a whole number in [{lo}, {hi}], "
                                             f"got {text!r}")
        return value
    parse.__name__ = "count"
    return parse


def mesh_type(text: str) -> tuple[int, int, int]:
    """``"2,3,3"`` -> (2, 3, 3): elements on crank, coupler, follower."""
    try:
        parts = tuple(int(p) for p in text.split(","))
        return check_mesh(parts)
    except (ValueError, ArgumentError):
        raise argparse.ArgumentTypeError(
            f"expected three element counts in [1, {MAX_ELEMENTS_PER_LINK}] like 2,3,3 "
            f"(crank, coupler, follower), got {text!r}") from None


_NEGATIVE_VALUE = re.compile(r"-(\d|\.\d|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: list[str]) -> list[str]:
    """``--mesh -1,2,2`` -> ``--mesh=-1,2,2`` so argparse reports the value, not a missing one.

    argparse takes a token starting with '-' that is not a plain negative number (``-1,2,2``,
    ``-inf``) for an option, and would report "expected one argument".
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if token.startswith("--") and "=" not in token and _NEGATIVE_VALUE.match(nxt):
            out.append(f"{token}={nxt}")
            i += 2
            continue
        out.append(token)
        i += 1
    return out


# --- shared options ---------------------------------------------------------------------------

def add_common(p: argparse.ArgumentParser, *, model: bool = True, out: str | None = None,
               spec: bool = True) -> None:
    """--spec (unless not ``spec``), --json, --progress, and optionally --model/--mesh and --out
    (``out``: its help)."""
    if spec:
        p.add_argument("--spec", type=Path, default=DEFAULT_SPEC_PATH, metavar="FILE.toml",
                       help="linkage spec with its [controller] and [signals] tables")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout and nothing else (progress off)")
    p.add_argument("--progress", action="store_true",
                   help="show progress on stderr even with --json")
    if out is not None:
        p.add_argument("--out", type=Path, default=None, metavar="DIR", help=out)
    if model:
        p.add_argument("--model", choices=ENGINES, default="erls", help="engine")
        p.add_argument("--mesh", type=mesh_type, default=None, metavar="N1,N2,N3",
                       help="elements on crank,coupler,follower (default: the spec's mesh of "
                            "that engine: [mesh] erls_elements / exudyn_elements)")


def load(args: argparse.Namespace) -> Configuration:
    """The configuration named by ``--spec``, every table checked."""
    from twin.loop.configuration import load_configuration
    return load_configuration(args.spec)


class Console:
    """Where a command talks: results on stdout, progress and notes on stderr.

    With ``--json`` stdout carries exactly one JSON object and progress is silent unless
    ``--progress`` was given; warnings always go to stderr.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self.json = bool(getattr(args, "json", False))
        self.show_progress = not self.json or bool(getattr(args, "progress", False))
        self.command = args.command

    def note(self, message: str) -> None:
        """A progress line (stderr)."""
        if self.show_progress:
            print(message, file=sys.stderr, flush=True)

    def warn(self, message: str) -> None:
        """A warning (stderr, always)."""
        print(f"twin {self.command}: warning: {message}", file=sys.stderr, flush=True)

    def notice(self, message: str) -> None:
        """A note that must be seen even with ``--json`` (stderr, always): a long wait."""
        print(f"twin {self.command}: {message}", file=sys.stderr, flush=True)

    def bar(self, total: int, unit: str, desc: str):
        """A tqdm progress bar on stderr (disabled when progress is silent)."""
        from tqdm import tqdm
        return tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, leave=False,
                    disable=not self.show_progress, mininterval=0.5, dynamic_ncols=True)

    def emit_json(self, obj: dict) -> None:
        """One strict JSON object on stdout (NaN and infinities become null)."""
        sys.stdout.write(dumps(obj) + "\n")
        sys.stdout.flush()

    def compiling_notice(self) -> None:
        """Say that the first run compiles the model's machine code (once per source change),
        and how long that takes (even with ``--json``: a silent wait of minutes looks hung)."""
        from model_builder.jit import cache_is_cold
        if cache_is_cold():
            self.notice(f"compiling the model's machine code (the first run after a change of "
                        f"the sources): {compile_estimate()}")


COLD_COMPILE_S = 30.0
"""A cold cache's compile of ``twin run``'s path on a quiet 2-core machine (s): the product
path ~25 s and the lockstep twin ~2.5 s (measured, issue 11)."""


def compile_estimate() -> str:
    """The expected duration of a cold compile, with the machine's load now."""
    load = os.getloadavg()[0]
    cores = os.cpu_count() or 1
    text = f"about {COLD_COMPILE_S:.0f} s on a quiet {cores}-core machine"
    if load > 0.5 * cores:
        busy = 1.0 + load / cores
        text += (f"; with the load now ({load:.1f} on {cores} cores) expect about "
                 f"{COLD_COMPILE_S * busy:.0f} s")
    return text


def output_dir(destination: Path, console: Console, argument: str = "--out"):
    """:class:`~twin.loop.outputs.OutputDir` for ``destination``, after saying where the
    partial folders of earlier runs with the same destination are (a run killed before it
    finished, or one still running)."""
    from twin.loop.outputs import OutputDir
    out = OutputDir(destination, argument)
    for path, pid, running in out.leftovers:
        if running:
            console.warn(f"another run (process {pid}) is writing {argument} {destination} "
                         f"now, in {path}")
        else:
            console.warn(f"an earlier run with {argument} {destination} did not finish "
                         f"(process {pid} is gone): what it wrote is in {path}"
                         + (" (its log: twin replay " + str(path) + ")"
                            if (path / "run.mcap").exists() else ""))
    return out


class StopFlag:
    """Ctrl-C as a request: the first SIGINT sets the flag the running loop polls; a second one
    raises KeyboardInterrupt at once."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self) -> bool:
        return self.requested

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


@contextmanager
def stop_on_sigint() -> Iterator[StopFlag]:
    """Install :class:`StopFlag` as the SIGINT handler for the block (restored afterwards).

    ``main`` installs one before any command runs, so that a Ctrl-C during the set-up is a
    request too; a nested call hands out the flag already installed.
    """
    current = signal.getsignal(signal.SIGINT)
    if isinstance(getattr(current, "__self__", None), StopFlag):
        yield current.__self__
        return
    flag = StopFlag()
    previous = signal.signal(signal.SIGINT, flag._handle)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def exit_code(status: str, checks_passed: bool = True) -> int:
    """The exit status of a run that ended with ``status``."""
    if status == "interrupted":
        return EXIT_INTERRUPTED
    if status != "completed" or not checks_passed:
        return EXIT_CHECK_FAILED
    return EXIT_OK
