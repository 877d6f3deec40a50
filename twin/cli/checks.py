"""Checks of command arguments against the spec, made before any work."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from model_builder.errors import ArgumentError
from twin.cli.common import Console

if TYPE_CHECKING:
    from model_builder.spec import LinkageSpec


def check_crank_angle(spec: LinkageSpec, alpha_rad: float, argument: str, console: Console
                      ) -> None:
    """Refuse an angle where the linkage cannot close or the ERLS is singular; warn outside the
    spec's operating range (where the ERLS was not checked regular)."""
    from model_builder.kinematics import can_assemble, dx_c_dq
    deg = math.degrees(alpha_rad)
    if not can_assemble(spec.geometry, alpha_rad):
        raise ArgumentError(argument, f"the linkage cannot assemble at {deg:g} deg")
    lo, hi = spec.alpha_range_rad
    rate = dx_c_dq(spec.geometry, alpha_rad)
    if abs(rate) < 1e-3 * spec.crank.length_m:
        raise ArgumentError(argument, f"the ERLS is singular at {deg:g} deg (dx_C/dalpha = "
                            f"{rate:.2e} m/rad)")
    if not lo - 1e-12 <= alpha_rad <= hi + 1e-12:
        console.warn(f"{argument} {deg:g} deg is outside the spec's operating range "
                     f"[{math.degrees(lo):g}, {math.degrees(hi):g}] deg "
                     f"([operating_range] of {spec.source})")


# Largest/smallest eigenvalue of M^-1 K the double-precision solvers resolve: measured on the
# prototype with EJ and EA scaled, the rigid saddle rate is within 0.1 % up to a ratio of 3e13
# and 0.9 % off at 3e15; beyond 1e17 it is lost.
CONDITIONING_LIMIT = 1e14


def warn_if_ill_conditioned(spec: LinkageSpec, console: Console) -> None:
    """Warn when the spec's stiffness-to-gravity ratio is beyond what the solvers resolve."""
    from model_builder.erls import build_erls, stiffness_ratio
    ratio = stiffness_ratio(build_erls(spec), spec.alpha_range_rad[0])
    if ratio > CONDITIONING_LIMIT:
        console.warn(f"the spec is ill-conditioned: the ratio of the stiffest to the softest "
                     f"mode (eigenvalues of M^-1 K) is {ratio:.1e}, beyond the {CONDITIONING_LIMIT:.0e} "
                     f"that double precision resolves; the rigid saddle rate and the lowest "
                     f"modes lose accuracy (very stiff links? EJ, EA of {spec.source})")


def load_checked(args, console: Console):
    """The configuration of ``--spec`` (every table checked), with a conditioning warning."""
    from twin.cli.common import load
    configuration = load(args)
    warn_if_ill_conditioned(configuration.linkage, console)
    return configuration
