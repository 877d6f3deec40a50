"""What the commands that run a loop share for watching it live: ``--foxglove`` and pacing.

``--foxglove [HOST:PORT]`` (``twin run``, ``twin step``, ``twin simulate``) streams the run's
log topics live through Foxglove's WebSocket server (:mod:`twin.logs.sinks`), on loopback only.
A simulation watched live (``--foxglove`` or ``--view``) is held to the wall clock
(:class:`RealTime`): at its own speed it would be over before a viewer has connected.
"""

from __future__ import annotations

import argparse
import sys
import time

from model_builder.errors import ArgumentError
from twin.logs.endpoint import DEFAULT_HOST, DEFAULT_PORT, Endpoint, claim, parse_endpoint

LAYOUT_FILE = "docs/foxglove-layout.json"


def endpoint_type(text: str) -> Endpoint:
    """argparse type of ``--foxglove``: a loopback ``HOST:PORT``."""
    try:
        return parse_endpoint(text)
    except ArgumentError as exc:
        raise argparse.ArgumentTypeError(exc.problem) from None


def add_foxglove_option(parser: argparse.ArgumentParser) -> None:
    """``--foxglove [HOST:PORT]``."""
    parser.add_argument(
        "--foxglove", nargs="?", const=Endpoint(), default=None, type=endpoint_type,
        metavar="HOST:PORT",
        help=f"stream the log's topics live to Foxglove (its WebSocket server, protocol "
             f"foxglove.sdk.v1) on HOST:PORT, {DEFAULT_HOST}:{DEFAULT_PORT} when given alone; "
             f"loopback only (port 0: any free one, printed); open it in Foxglove with "
             f"'Open connection', the layout in {LAYOUT_FILE}")


def live_endpoint(args: argparse.Namespace) -> Endpoint | None:
    """The ``--foxglove`` endpoint, its port checked free (chosen, for port 0), its URL printed
    on stderr; None without the option.

    Raises
    ------
    ArgumentError
        The port is taken (nothing has run yet).
    """
    if args.foxglove is None:
        return None
    endpoint = claim(args.foxglove)
    print(f"Foxglove live stream: {endpoint.url} (Foxglove: Open connection -> Foxglove "
          f"WebSocket; layout {LAYOUT_FILE})", file=sys.stderr, flush=True)
    return endpoint


class RealTime:
    """Hold a simulation to the wall clock (for watching it live): deadline pacing."""

    def __init__(self) -> None:
        self.start = time.perf_counter()

    def wait(self, t_s: float) -> None:
        """Sleep until ``t_s`` (s of run time) after the start, if that is still ahead."""
        delay = self.start + t_s - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
