"""Every ``--help`` is plain text: no reST markup from the docstrings it is built from."""

import argparse
import re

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
