"""Every ``--help`` is plain text: no reST markup from the docstrings it is built from."""

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

from twin.cli import build_parser
from twin.cli.common import plain_text

# reST inline markup a terminal would show raw: strong/emphasis, literals, roles.
MARKUP = re.compile(r"\*\*|``|:[a-z]+:`|`"
                    r"|(?:^|(?<=[\s(]))\*[A-Za-z][^*\n]*\*(?=[\s.,;:)]|$)", re.MULTILINE)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_help_text_is_plain_text():
    parser = build_parser()
    commands = _subparsers(parser)
    assert {"run", "job", "bench", "validate", "sweep", "tune", "calibrate"} <= set(commands)
    texts = {"twin": parser.format_help()} | {name: sub.format_help()
                                              for name, sub in commands.items()}
    for name, text in texts.items():
        found = MARKUP.search(text)
        context = found and text[max(0, found.start() - 40):found.end() + 40]
        assert found is None, f"twin {name} --help shows {context!r}"


HELP_IN_A_FRESH_PROCESS = """
import sys
from tests.test_help import _subparsers
from twin.cli import build_parser
parser = build_parser()
texts = [parser.format_help()] + [p.format_help() for p in _subparsers(parser).values()]
print(len(texts), *sorted(m for m in sys.modules if m.split(".")[0] in sys.argv[1:]))
"""


def test_the_parser_and_every_help_import_no_engine():
    """Issue 20: ``twin --help``, every command's ``--help`` and every argument check before a
    command runs cost no engine: numba, Exudyn, scipy, the MCAP reader, Foxglove's SDK and
    meshcat (3 s of CPU together) are imported by the commands themselves when they run."""
    engines = ["numba", "exudyn", "scipy", "mcap", "foxglove", "meshcat"]
    child = subprocess.run([sys.executable, "-c", HELP_IN_A_FRESH_PROCESS, *engines],
                           cwd=Path(__file__).resolve().parents[1], capture_output=True,
                           text=True, timeout=120, check=True)
    n_texts, *imported = child.stdout.split()
    assert int(n_texts) >= 15 and imported == []


@pytest.mark.parametrize("rest, plain", [
    ("1. **Step per engine.**  The", "1. Step per engine.  The"),
    ("(:func:`validation.spectra.response_frequencies`, as",
     "(validation.spectra.response_frequencies, as"),
    ("the twin (:class:`~twin.lockstep.observer.LockstepTwin`)", "the twin (LockstepTwin)"),
    ("see :mod:`the loop <twin.loop.compiled>` here", "see the loop here"),
    ("as ``benchmarks/erls_open_loop.py`` does, `make run` too",
     "as 'benchmarks/erls_open_loop.py' does, 'make run' too"),
    ("a *stiff* link, 2 * 3 = 6, --x*", "a stiff link, 2 * 3 = 6, --x*"),
    ("DIR/parts/*.parquet as it ends, DIR/figures/*.png", "DIR/parts/*.parquet as it ends, "
                                                         "DIR/figures/*.png"),
])
def test_plain_text_of_rest_markup(rest, plain):
    assert plain_text(rest) == plain
