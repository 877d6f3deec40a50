"""The one exception hierarchy of the project.

Every error the packages raise on purpose derives from :class:`TwinError`, so a caller (the CLI,
the lockstep loop) can tell a reported problem from a bug.  Each message names what was wrong
(the field, the argument) and the value it got.

The errors of bad input -- a wrong field of a file (:class:`SpecError`), a wrong argument
(:class:`ArgumentError`) -- are also :class:`ValueError` s, as scipy's and python-control's are,
so a library user catches them the usual way (``except ValueError``) as well as by the root.
"""

from __future__ import annotations


class TwinError(Exception):
    """Root of every error raised on purpose by the twin."""


class SpecError(TwinError, ValueError):
    """A field of a specification file (linkage, controller, signals, profile, study) is wrong.

    Parameters
    ----------
    field : str
        Dotted name of the offending field, e.g. ``"links.crank.length_m"``.
    problem : str
        What is wrong, in the form "expected ..., got ...".
    source : str, optional
        The file the field came from.
    """

    def __init__(self, field: str, problem: str, source: str | None = None) -> None:
        self.field = field
        self.problem = problem
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}field '{field}': {problem}")


class ArgumentError(TwinError, ValueError):
    """An argument of a function or a command is wrong.

    Parameters
    ----------
    argument : str
        Its name as the caller wrote it, e.g. ``"dt_s"`` or ``"--duration"``.
    problem : str
        What is wrong, in the form "expected ..., got ...".
    """

    def __init__(self, argument: str, problem: str) -> None:
        self.argument = argument
        self.problem = problem
        super().__init__(f"{argument}: {problem}")


class AssemblyError(TwinError):
    """The rigid linkage does not close at the requested crank angle."""


class SolverError(TwinError):
    """A numerical solve (static equilibrium, Newton step) did not converge."""


class PlantStateError(TwinError):
    """A plant was asked to step while it is not ready (not reset, or failed)."""
