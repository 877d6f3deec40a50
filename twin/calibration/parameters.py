"""What a calibration may fit: spec numbers by their TOML path, and the fit's scaled coordinates.

A parameter is any number of the spec by its dotted path (as in a study,
:mod:`twin.studies.document`); the default set is the issue's: the three links' EJ, the motor's
Coulomb and viscous friction, the lumped masses at B and C, the stiffness-proportional Rayleigh
coefficient.  Short names are accepted for those (``crank_ej``, ``coulomb``, ...).

The fit works in dimensionless coordinates x = (p - p0) / s: a relative change for a number
whose start p0 is not zero (s = |p0|), and units of a physical scale for the friction, which a
spec may start at zero (s = max(|p0|, 0.01 N m) for Coulomb friction, max(|p0|, 1e-4 N m s/rad)
for viscous friction: the size of the default rig profile's).  Bounds keep every value
physical (masses, stiffnesses and damping between 1/5 and 5 times the start, friction >= 0).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from model_builder.errors import ArgumentError

DEFAULT_HORIZON_S = 0.5
"""How long a segment of a log lasts from its move (s): the move, its vibrations and their
decay (:mod:`twin.calibration.logs`)."""

ALIASES = {
    "crank_ej": "links.crank.flexural_stiffness_nm2",
    "coupler_ej": "links.coupler.flexural_stiffness_nm2",
    "follower_ej": "links.follower.flexural_stiffness_nm2",
    "coulomb": "motor.coulomb_friction_nm",
    "viscous": "motor.viscous_friction_nm_s_per_rad",
    "mass_b": "joints.mass_b_kg",
    "mass_c": "joints.mass_c_kg",
    "stiffness_damping": "damping.stiffness_proportional_s",
}
DEFAULT_PARAMETERS = tuple(ALIASES.values())
# Physical scales of numbers a spec may hold at zero (the default rig profile's friction).
ABSOLUTE_SCALES = {"motor.coulomb_friction_nm": 0.01,
                   "motor.viscous_friction_nm_s_per_rad": 1e-4}
RELATIVE_RANGE = (0.2, 5.0)
ABSOLUTE_MAX_SCALES = 100.0
# Forward-difference steps in x: 0.2 % of a relative parameter, 0.05 of a friction scale.
RELATIVE_STEP = 2e-3
ABSOLUTE_STEP = 0.05
BOUND_MARGIN = 1.0
PLAUSIBLE_CHANGE = {"flexural_stiffness_nm2": 0.25}
"""Largest relative change of a number of each kind (by the end of its path) that counts as a
calibration.  A link's EJ follows from its modulus (steel: +-3 %) and its section (a strip's
thickness tolerance of +-5 % is +-15 % in I ~ t^3): an estimate beyond +-25 % is the number
absorbing what the model leaves out, not a measurement of it."""


@dataclass(frozen=True)
class FitParameter:
    """One fitted number.

    Attributes
    ----------
    path : str
        Its dotted TOML path.
    name : str
        Its short name (the alias, or the path).
    start : float
        Its value in the base spec.
    scale : float
        x = (value - start) / scale.
    lower, upper : float
        Bounds on the value.
    step : float
        Forward-difference step in x.
    """

    path: str
    name: str
    start: float
    scale: float
    lower: float
    upper: float
    step: float

    def value(self, x: float) -> float:
        return self.start + self.scale * float(x)

    def x_of(self, value: float) -> float:
        return (float(value) - self.start) / self.scale

def parse_names(text: str | None) -> tuple[str, ...]:
    """``"crank_ej,coulomb"`` or dotted paths -> the paths (default: :data:`DEFAULT_PARAMETERS`).

    Raises
    ------
    ArgumentError
        For an empty name or a name given twice.
    """
    if text is None:
        return DEFAULT_PARAMETERS
    names = [n.strip() for n in text.split(",")]
    if not all(names):
        raise ArgumentError("--params", f"expected comma-separated names, got {text!r}")
    paths = tuple(ALIASES.get(n, n) for n in names)
    if len(set(paths)) != len(paths):
        raise ArgumentError("--params", f"expected each parameter once, got {text!r}")
    return paths


def fit_parameters(document: Mapping[str, Any], paths: tuple[str, ...]) -> tuple[FitParameter, ...]:
    """The :class:`FitParameter` of each path of the spec ``document`` (parsed TOML).

    Raises
    ------
    SpecError
        A path that does not lead to a number of the spec.
    ArgumentError
        A number that starts at zero and has no physical scale (nothing to scale it by).
    """
    from twin.studies.document import number_at
    names = {path: alias for alias, path in ALIASES.items()}
    out = []
    for path in paths:
        start = float(number_at(document, path))
        if path in ABSOLUTE_SCALES:
            scale = max(abs(start), ABSOLUTE_SCALES[path])
            lo, hi, step = 0.0, start + ABSOLUTE_MAX_SCALES * scale, ABSOLUTE_STEP
        elif start == 0.0:
            raise ArgumentError("--params", f"{path} is 0 in the spec: give it a non-zero "
                                f"start (the fit scales it by its start)")
        else:
            scale = abs(start)
            lo, hi = sorted((start * RELATIVE_RANGE[0], start * RELATIVE_RANGE[1]))
            step = RELATIVE_STEP
        out.append(FitParameter(path, names.get(path, path), start, scale, lo, hi, step))
    return tuple(out)


def with_motor_paths(document: dict, paths: tuple[str, ...]) -> dict:
    """``document`` (parsed TOML, changed in place) with every ``motor.*`` path of ``paths``
    present: the built-in spec's value where the spec has none (its ``[motor]`` fields are
    optional, no friction where left out)."""
    from model_builder.spec import builtin_table
    defaults = builtin_table("motor")
    for path in paths:
        if path.startswith("motor."):
            key = path.split(".", 1)[1]
            document.setdefault("motor", {}).setdefault(key, defaults.number(key))
    return document


def values_of(parameters: tuple[FitParameter, ...], x: np.ndarray) -> dict[str, float]:
    """Spec numbers by path of the coordinates ``x``."""
    return {p.path: p.value(xi) for p, xi in zip(parameters, x)}


def interior_start(x: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``x`` with every coordinate that sits on a bound moved into the box by
    :data:`BOUND_MARGIN` (at most a quarter of the range), the others as they are: the
    optimiser's first point.

    scipy's ``trf`` makes its start strictly feasible by ~1e-10 and sizes its first trust
    region by the start's norm: from a friction of zero on its bound it would take steps of
    1e-10 and stop there.  A margin of one physical scale (0.01 N m, 1e-4 N m s/rad) is the
    size of a rig's friction.
    """
    lo, hi = bounds
    margin = np.minimum(BOUND_MARGIN, 0.25 * (hi - lo))
    return np.where(x <= lo, lo + margin, np.where(x >= hi, hi - margin, x))


def bounds_of(parameters: tuple[FitParameter, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of x."""
    return (np.array([p.x_of(p.lower) for p in parameters]),
            np.array([p.x_of(p.upper) for p in parameters]))


def implausible(parameters: tuple[FitParameter, ...], x: np.ndarray,
                candidates: np.ndarray) -> dict[str, str]:
    """Name -> why, for each candidate whose value at ``x`` changed from its start by more than
    :data:`PLAUSIBLE_CHANGE` allows for its kind (the others have no such limit)."""
    out = {}
    for p, xi, candidate in zip(parameters, x, candidates):
        limit = next((v for k, v in PLAUSIBLE_CHANGE.items() if p.path.endswith(k)), None)
        if not candidate or limit is None or p.start == 0.0:
            continue
        change = p.value(xi) / p.start - 1.0
        if abs(change) > limit:
            out[p.name] = (f"the fit moved it by {change:+.0%}, beyond the {limit:.0%} a "
                           f"physical spread allows: it absorbs a model error the logs show "
                           f"elsewhere, so it is kept at the spec's value")
    return out
