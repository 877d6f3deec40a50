"""Commissioning a rig: the excitation that makes the logs determine what they can, and the
verdict of the check that follows the calibration (``twin commission``, docs/calibration.md).

**The excitation.**  The calibration fits every move from rest (:mod:`twin.calibration.logs`):
the links' EJ from the vibrations after it, the friction and the masses from the crank's rigid
motion under the delivered torque.  The paper's step is one move, one direction, one speed:
Coulomb friction (``-Tc sign(w)``) and viscous friction (``-b w``) then act as one torque, and
a lumped mass's weight changes with the pose it is not moved from.  So the commissioning
reference is a staircase between the operating range's poses (0, 15, 30, 45 deg of the
prototype's 0-45 deg) with steps of both signs and three sizes (15, 30, 45 deg: the peak speed
grows with the step, which is what separates ``b w`` from ``Tc``), each held
:data:`HOLD_S` so the links are at rest again before the next (a segment needs 50 ms of rest
before its move and lasts 0.5 s).

**The check.**  After the fit, a short lockstep run of the calibrated twin beside the same rig
(the default back-and-forth reference); its frames are rerun on the base spec too, so the
residuals before and after are those of the same frames.  :func:`verdict` says whether the
calibrated twin is at least as close to the rig on every gauge and raised no event.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from controller.references import Staircase

if TYPE_CHECKING:
    from model_builder.spec import LinkageSpec

HOLD_S = 1.5
"""Rest at each pose of the staircase (s): the step settles in 0.7 s (Table 4), the next
segment needs its 50 ms of rest, and its 0.5 s horizon ends before the next move."""
FIRST_MOVE_S = 0.5
DEFAULT_DURATION_S = 20.0
CHECK_DURATION_S = 8.0
# The poses visited, as fractions of the operating range: steps of 1/3, 2/3 and 3/3 of it, up
# and down, from every pose (0, 15, 30, 45 deg for the prototype).
STAIRS = (0.0, 1 / 3, 1.0, 2 / 3, 0.0, 1.0, 1 / 3, 2 / 3, 1.0, 0.0, 2 / 3, 1 / 3, 0.0)
RESIDUAL_KEYS = ("alpha_sectors", "c1_per_m", "c3_per_m")
WORSE = 1.05
"""The check fails on a gauge whose residual RMS grew beyond this factor (5 %: the run-to-run
scatter of the RMS of a few seconds of frames)."""


def commissioning_reference(spec: LinkageSpec, duration_s: float = DEFAULT_DURATION_S
                            ) -> Staircase:
    """The staircase of :data:`STAIRS` over ``spec``'s operating range, as many steps as fit
    in ``duration_s`` (each held :data:`HOLD_S`, the first at :data:`FIRST_MOVE_S`), cycling."""
    lo, hi = spec.alpha_range_rad
    n = max(1, math.floor((duration_s - FIRST_MOVE_S) / HOLD_S))
    poses = [STAIRS[1 + i % (len(STAIRS) - 1)] for i in range(n)]
    return Staircase(lo, tuple(FIRST_MOVE_S + HOLD_S * i for i in range(n)),
                     tuple(lo + f * (hi - lo) for f in poses))


def verdict(before: dict, after: dict, events: list[dict]) -> tuple[bool, list[str]]:
    """Whether the check passed, and why not: ``before`` and ``after`` are the lockstep
    residual RMS on the base and the calibrated spec (``RESIDUAL_KEYS``), ``events`` those the
    calibrated twin's monitor raised."""
    reasons = [f"the {key} residual grew from {before[key]:.4g} to {after[key]:.4g}"
               for key in RESIDUAL_KEYS[1:] if after[key] > WORSE * before[key]]
    reasons += [f"the calibrated twin raised {e['kind']} ({e['cause']}, {e['where']}) at "
                f"{e['t']:.3f} s" for e in events]
    return not reasons, reasons
