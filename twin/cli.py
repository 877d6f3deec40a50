"""The ``twin`` command line."""

import sys


def main(argv=None) -> int:
    print("twin: no commands yet", file=sys.stderr)
    return 2
