"""The motor shaft's friction law, written once: the twin's plant input and the emulated rig's.

Friction on the motor shaft at A (rotor bearings, brake, collar) opposes the hub's rate w:

    tau_f(w) = -(Tc tanh(w / w_s) + b w),

Coulomb friction Tc smoothed over the speed scale w_s (odd, continuous, of slope Tc / w_s at
rest: no switching at zero speed) plus viscous friction b.  It is evaluated at the hub's rate
at the start of a torque interval and held over it, as a drive's friction observer or the
emulated rig's drive sees it once per tick.  Held friction is a sampled damper of slope
Tc / w_s + b at rest: on the hub inertia J_A alone (the least inertia the shaft can show) one
interval dt removes the fraction (Tc / w_s + b) dt / J_A of the hub's speed, which must stay at
or below :data:`FRICTION_SAMPLING_LIMIT` for the sampled law never to reverse the rate
(:func:`sampling_divisions` splits a longer interval).

The compiled :func:`friction_torque_k` is what every caller runs: the ERLS plant
(:mod:`model_builder.erls.plant`, also inside the compiled loop of :mod:`twin.loop.compiled`) and
the emulated rig (:mod:`hil.emulated_rig`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from model_builder.jit import njit
from model_builder.tables import table_field

FRICTION_SAMPLING_LIMIT = 0.5
"""Largest fraction of the hub's speed one held friction sample may remove."""


@dataclass(frozen=True)
class MotorFriction:
    """Friction on the motor shaft at A (SI units): the spec's ``[motor]`` table.

    Attributes
    ----------
    coulomb_nm : float
        Coulomb friction torque Tc (N m), ``coulomb_friction_nm``.
    viscous_nm_s_per_rad : float
        Viscous friction coefficient b (N m s/rad), ``viscous_friction_nm_s_per_rad``.
    smoothing_rad_per_s : float
        Speed scale w_s of the smoothed Coulomb term Tc tanh(w / w_s) (rad/s),
        ``friction_smoothing_rad_per_s``.
    """

    coulomb_nm: float = table_field(key="coulomb_friction_nm", minimum=0.0)
    viscous_nm_s_per_rad: float = table_field(key="viscous_friction_nm_s_per_rad", minimum=0.0)
    smoothing_rad_per_s: float = table_field(key="friction_smoothing_rad_per_s", positive=True)

    @property
    def is_zero(self) -> bool:
        return self.coulomb_nm == 0.0 and self.viscous_nm_s_per_rad == 0.0

    @property
    def slope_at_rest_nm_s_per_rad(self) -> float:
        """-d tau_f / d w at w = 0: Tc / w_s + b (N m s/rad)."""
        return self.coulomb_nm / self.smoothing_rad_per_s + self.viscous_nm_s_per_rad



@njit
def friction_torque_k(rate_rad_per_s, coulomb_nm, viscous_nm_s_per_rad, smoothing_rad_per_s):
    """Friction torque (N m) on the shaft at hub rate ``rate_rad_per_s``: the law above."""
    return -(coulomb_nm * math.tanh(rate_rad_per_s / smoothing_rad_per_s)
             + viscous_nm_s_per_rad * rate_rad_per_s)


def friction_torque_nm(rate_rad_per_s: float, friction: MotorFriction) -> float:
    """Friction torque (N m, opposing ``rate_rad_per_s``) of ``friction``."""
    return float(friction_torque_k(float(rate_rad_per_s), friction.coulomb_nm,
                                   friction.viscous_nm_s_per_rad, friction.smoothing_rad_per_s))


def sampling_divisions(friction: MotorFriction, inertia_a_kgm2: float, dt_s: float) -> int:
    """Equal parts of an interval ``dt_s`` each holding one friction sample, so that none
    removes more than :data:`FRICTION_SAMPLING_LIMIT` of the hub's speed (1 for a 2 ms tick
    with the default rig profile's friction: fraction 0.41)."""
    if friction.is_zero:
        return 1
    fraction = friction.slope_at_rest_nm_s_per_rad * dt_s / inertia_a_kgm2
    return max(1, math.ceil(fraction / FRICTION_SAMPLING_LIMIT - 1e-9))
