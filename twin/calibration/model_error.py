"""The twin's model-form error in a calibration: what the noise statistics cannot see.

The fit's standard deviations (:mod:`twin.calibration.identifiability`) assume the twin is the
rig's model with other numbers.  It is not: the ERLS twin and a rig (here the Exudyn emulator,
elsewhere the prototype) differ in how they discretise the links, the joints and the gauges
(~0.14 % in the crank's mode, ~4 noise units of C1 at the true numbers), and the fit moves the
parameters to absorb that.  The part of the error this leaves is measured: commission rigs whose
truth is known (Exudyn rigs drawn from the physical spread, ``benchmarks/fault_campaign.py
--model-error``), take each estimate's error against its truth, and model its spread beyond the
statistical standard deviation as

    s_model(Tc) = constant + growth * (Tc / COULOMB_REFERENCE_NM) ** exponent

where Tc is the calibration's own Coulomb friction (N m): the Coulomb switching at every swing
of the hub rings the crank, differently in the two engines, so what the twin cannot explain
grows with the rig's friction.  ``s_model`` is relative to the value for a number with a scale
of its own (EJ, masses, damping), in the parameter's unit for the friction (which a rig may have
near zero).  Its numbers are the maximum-likelihood fit of ``error ~ N(0, std_statistical^2 +
s_model^2)`` over those rigs, the exponent chosen among a few by Akaike's criterion
(:mod:`validation.model_form`).  A systematic part (the damping's +2 to +5 %) is carried in the
spread, not subtracted: it is the difference between two models of the rig, of a size and sign
that the prototype need not share.  The reported standard deviation is the statistical one with
``s_model`` added in quadrature (:func:`with_model_error`).

A parameter whose model-form error is beyond what the logs could tell from a real change is
**not observable** with these gauges: it is not fitted, and the report says why
(:data:`NOT_OBSERVABLE`).

The numbers below were measured on :data:`MEASURED_ON` (the commissioning excitation of ``twin
commission``, 20 s); on other logs (a ``twin run`` of the back-and-forth reference) the error
of the same twin is of the same kind, its size not measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

COULOMB_PATH = "motor.coulomb_friction_nm"
COULOMB_REFERENCE_NM = 0.05
"""The top of the physical spread of a drive's Coulomb friction (the campaign's 0.005-0.05 N m):
``growth`` is the model-form error's Coulomb part there."""


@dataclass(frozen=True)
class ModelForm:
    """The model-form standard deviation of one parameter as a function of the Coulomb friction.

    Attributes
    ----------
    kind : str
        ``relative`` (a fraction of the value) or ``absolute`` (in the parameter's unit).
    constant : float
        The part present on a rig without Coulomb friction.
    growth : float
        The part that grows with the Coulomb friction, at :data:`COULOMB_REFERENCE_NM`.
    exponent : float
        How it grows: ``(Tc / COULOMB_REFERENCE_NM) ** exponent``.
    """

    kind: str
    constant: float
    growth: float = 0.0
    exponent: float = 1.0

    def size(self, coulomb_nm: float) -> float:
        """The model-form s.d. (relative, or in the parameter's unit) at Coulomb friction
        ``coulomb_nm`` (N m)."""
        ratio = max(0.0, coulomb_nm) / COULOMB_REFERENCE_NM
        return self.constant + self.growth * ratio ** self.exponent


MEASURED_ON = ("37 Exudyn rigs drawn from the physical spread, commissioned unpaced on 20 s: rigs "
               "0-13, 22, 24, 25 of seed 2021 (benchmarks/fault_campaign.py --model-error "
               "--profiles 14 --rigs 22,24,25 --seed 2021; the last three for their Coulomb "
               "friction near the spread's top) and the campaign's 20 (seed 21); checked out of "
               "sample: seed 2021's terms on the campaign's rigs, and each rig against the "
               "terms of the other 36 (docs/calibration.md)")
MEASURED_COULOMB_NM = (0.0059, 0.0495)
"""The calibrated Coulomb friction of those rigs, lowest and highest (N m): beyond, the growth is
extrapolated (the report says so)."""
MODEL_FORM = {
    # (Tc: the calibrated Coulomb friction.)  Crank EJ: +0.29 % mean, rms 0.30 %, statistical
    # 0.18 %, on every rig alike
    "links.crank.flexural_stiffness_nm2": ModelForm("relative", 0.0024),
    # rms error 0.22 % within the statistical 0.84 %
    "links.follower.flexural_stiffness_nm2": ModelForm("relative", 0.0),
    # mass B +0.4 to +1.1 %, mass C -0.9 to -2.1 % on the five rigs above 0.048 N m, within
    # 0.7 % / 1.2 % below 0.045 N m
    "joints.mass_b_kg": ModelForm("relative", 0.0, 0.0089, 8.0),
    "joints.mass_c_kg": ModelForm("relative", 0.0, 0.015, 8.0),
    # +1.7 to +5.1 % below 0.048 N m (statistical 1.7-4 %), +7 to +20 % above
    "damping.stiffness_proportional_s": ModelForm("relative", 0.014, 0.13, 8.0),
    # -9.2e-4 / -8.2e-4 / -6.0e-4 N m on three rigs of 0.049 N m (statistical 0.9-2.6e-4),
    # within the statistical s.d. (1-5e-4) nearly everywhere below 0.048
    COULOMB_PATH: ModelForm("absolute", 0.0, 6.8e-4, 8.0),
    # +1.2e-4 on low-friction rigs against 0.5e-4 statistical; +2.1e-4 and +2.5e-4 N m s/rad
    # on two rigs of 0.049 N m whose statistical s.d. collapsed to 2e-6
    "motor.viscous_friction_nm_s_per_rad": ModelForm("absolute", 4.9e-5, 1.5e-4, 8.0),
}
"""Per parameter path, its :class:`ModelForm` (see the module; the measured figures are in
docs/calibration.md)."""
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


def model_form_std(path: str, value: float, coulomb_nm: float) -> float:
    """The model-form standard deviation of the parameter at ``path`` when its estimate is
    ``value`` (in its unit) and the calibration's Coulomb friction is ``coulomb_nm`` (N m);
    0 for a parameter not measured."""
    form = MODEL_FORM.get(path)
    if form is None:
        return 0.0
    size = form.size(coulomb_nm)
    return size * abs(value) if form.kind == "relative" else size


def with_model_error(path: str, value: float, std_statistical: float,
                     coulomb_nm: float) -> float:
    """The reported standard deviation: the statistical one and the model-form one
    (:func:`model_form_std`) in quadrature."""
    return math.hypot(std_statistical, model_form_std(path, value, coulomb_nm))
