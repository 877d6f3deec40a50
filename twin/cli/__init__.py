"""The ``twin`` command line: one module per command, each thin over the experiment layer.

Nothing imports this package; it sits on top of every other layer.  Building the parser, every
``--help`` and the argument checks a command makes before it runs import no engine (numba,
Exudyn, scipy, the MCAP reader, Foxglove's SDK, meshcat: 3 s of CPU together): the names and
defaults a parser shows live in modules that import none, and a command imports its engines
inside the functions that run it, once its arguments are known good -- a bad argument, a key
file that is a FIFO, ``--help`` answer in a fraction of a second
(``tests/test_help.py``, ``tests/test_rig_link.py``).
"""

from __future__ import annotations

import argparse
import sys

from model_builder.errors import TwinError
from twin import package_version
from twin.cli import (bench, calibrate, commission, export_fmu, job, modes, replay, rig_emulator,
                      run, simulate, step, sweep, tune, validate)
from twin.cli.common import (EXIT_BAD_INPUT, EXIT_CODES_HELP, EXIT_INTERRUPTED, Console,
                             HelpFormatter, join_negative_values, stop_on_sigint)

COMMANDS = (run, job, modes, simulate, step, validate, replay, rig_emulator, bench, sweep, tune,
            calibrate, commission, export_fmu)
DESCRIPTION = """\
Digital twin of the flexible four-bar linkage of Trevisani (J. Sound Vib. 268, 2003): the ERLS
finite-element model, its Exudyn reference, the paper's controller in one 2 ms loop.

Every command takes --spec FILE.toml (default: the paper's prototype); --json prints exactly one
JSON object on stdout; progress and warnings go to stderr; --out DIR (where offered) receives
files, written in a hidden folder and renamed into place when the command ends."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="twin", description=DESCRIPTION,
                                     epilog=EXIT_CODES_HELP, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"twin {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status (see ``twin --help``)."""
    argv = join_negative_values(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(argv)
    Console(args).compiling_notice()
    try:
        with stop_on_sigint():
            return args.func(args)
    except TwinError as exc:
        print(f"twin {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"twin {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
