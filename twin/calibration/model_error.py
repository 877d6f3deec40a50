"""The twin's model-form error in a calibration: what the noise statistics cannot see.

The fit's standard deviations (:mod:`twin.calibration.identifiability`) assume the twin is the
rig's model with other numbers.  It is not: the ERLS twin and a rig (here the Exudyn emulator,
elsewhere the prototype) differ in how they discretise the links, the joints and the gauges
(~0.14 % in the crank's mode, ~4 noise units of C1 at the true numbers), and the fit moves the
parameters to absorb that.  The part of the error this leaves is measured: commission rigs whose
truth is known (Exudyn rigs drawn from the physical spread, ``benchmarks/fault_campaign.py
--model-error``), take each estimate's error against its truth, and keep what its statistical
standard deviation does not explain,

    s_model^2 = mean(error^2) - mean(std_statistical^2)   (0 when negative),

relative to the value for a number with a scale of its own (EJ, masses, damping), in its unit
for the friction (which a rig may have near zero).  The reported standard deviation is the
statistical one with ``s_model`` added in quadrature (:func:`with_model_error`).

A parameter whose model-form error is beyond what the logs could tell from a real change is
**not observable** with these gauges: it is not fitted, and the report says why
(:data:`NOT_OBSERVABLE`).

The numbers below were measured on :data:`MEASURED_ON` (the commissioning excitation of ``twin
commission``, 20 s); on other logs (a ``twin run`` of the back-and-forth reference) the error
of the same twin is of the same kind, its size not measured.
"""

from __future__ import annotations

import math

MEASURED_ON = ("8 Exudyn rigs drawn from the physical spread (benchmarks/fault_campaign.py "
               "--model-error --profiles 8 --seed 2021), commissioned unpaced, 20 s")
MODEL_FORM = {
    # mean error +0.31 % on all eight rigs (rms 0.31 %), statistical s.d. 0.18 %
    "links.crank.flexural_stiffness_nm2": ("relative", 0.0026),
    # mean error +3.1 % (rms 3.2 %), statistical s.d. 2.8 %
    "damping.stiffness_proportional_s": ("relative", 0.016),
    # below: the rms error within the rms statistical s.d.
    "links.follower.flexural_stiffness_nm2": ("relative", 0.0),
    "joints.mass_b_kg": ("relative", 0.0),
    "joints.mass_c_kg": ("relative", 0.0),
    "motor.coulomb_friction_nm": ("absolute", 0.0),
    # mean error +0.23e-4 N m s/rad, rms 0.63e-4 against a statistical 0.81e-4, with each
    # channel weighted by its misfit (twin.calibration.fit); before that weighting +1.45e-4,
    # rms 1.56e-4 on four of these rigs, and 1.33e-4 was carried
    "motor.viscous_friction_nm_s_per_rad": ("absolute", 0.0),
}
"""Per parameter path: how its model-form error scales, and its size (relative, or in the
parameter's unit)."""
NOT_OBSERVABLE = {
    "links.coupler.flexural_stiffness_nm2": (
        "not observable with these gauges: the coupler carries none, and its stiffness reaches "
        "C1 and C3 only through the coupler's 51 Hz mode, below the two engines' model "
        "difference -- fitted, it moved by +82 % to +91 % on four Exudyn rigs whose coupler "
        "was within 5 % of the spec (docs/calibration.md), absorbing that difference; kept at "
        "the spec's value"),
}
"""Parameters the calibration does not fit, with the reason the report gives."""
FIXED = {
    "motor.friction_smoothing_rad_per_s": (
        "fixed at the spec's value, not fitted: the speed scale of the smoothed Coulomb law "
        "is the crank moving about one encoder sector (3.8e-4 rad) per 2 ms tick, so the logs "
        "resolve no speed inside it; the rig's drive must share the law (the emulated rig's "
        "profile does)"),
}
"""Numbers of the friction law the fit holds fixed, with the reason the report gives."""


def model_form_std(path: str, value: float) -> float:
    """The model-form standard deviation of the parameter at ``path`` when its estimate is
    ``value`` (in its unit; 0 for a parameter not measured)."""
    kind, size = MODEL_FORM.get(path, ("absolute", 0.0))
    return size * abs(value) if kind == "relative" else size


def with_model_error(path: str, value: float, std_statistical: float) -> float:
    """The reported standard deviation: the statistical one and the model-form one in
    quadrature."""
    return math.hypot(std_statistical, model_form_std(path, value))
