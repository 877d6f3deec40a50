"""Position control of section 4.3.1 of [Trevisani 2003]: the PID-like regulator and the gravity
compensator, in encoder sectors like the paper's gains.

Each part is a pure function or one small stateful class stepped once per sample; the laws
themselves are the compiled step functions of :mod:`controller.laws`.
"""

from __future__ import annotations

import numpy as np

from model_builder.errors import ArgumentError
from model_builder.spec import LinkageSpec

from controller.config import DERIVATIVE_DISCRETISATIONS, DERIVATIVE_LIMITS, INTEGRAL_READINGS
from controller.laws import (clip, derivative_coefficients, derivative_step, gravity_parameters,
                             gravity_torque, integral_step)

__all__ = ["DerivativeFilter", "SaturatedIntegral", "clip", "gravity_compensation_nm",
           "position_error_sectors", "proportional_nm"]


def position_error_sectors(reference_sectors: float, measured_sectors: float) -> float:
    """Position error e = reference - measured crank angle, in encoder sectors."""
    return reference_sectors - measured_sectors


def proportional_nm(kp_nm_per_sector: float, error_sectors: float) -> float:
    """M_p = Kp e, eq. (27): N m from a position error in sectors."""
    return kp_nm_per_sector * error_sectors


def gravity_compensation_nm(spec: LinkageSpec, measured_alpha_rad: float) -> float:
    """Gravity compensator (section 4.3.1): the rigid kinetostatic torque (N m) that holds the
    linkage at the measured crank angle (rad); NaN where the linkage cannot close."""
    params = np.zeros(13)
    return float(gravity_torque(np.concatenate([params, gravity_parameters(spec)]),
                                float(measured_alpha_rad)))


class DerivativeFilter:
    """Filtered error rate through D(s) = s / (1 + s Tc), eq. (24), limited to |.| <= S1, eq. (26).

    Discretised at the sampling time T by Tustin's rule s -> (2/T)(z - 1)/(z + 1):

        y_k = (2 (e_k - e_{k-1}) - (T - 2 Tc) y_{k-1}) / (T + 2 Tc)

    or by the backward difference s -> (1 - 1/z)/T:

        y_k = (Tc y_{k-1} + e_k - e_{k-1}) / (T + Tc).

    With ``limit="output"`` the bound acts on the output only and the filter stays linear
    (eq. (26) bounds the signal); with ``limit="state"`` the clipped value is also what the next
    sample remembers as y_{k-1}.

    Parameters
    ----------
    tc_s, sampling_time_s : float
        Tc and T (s).
    s1_sectors_per_s : float
        The bound S1 on the output (sectors/s).
    method : {"tustin", "backward_euler"}
    limit : {"output", "state"}
    """

    def __init__(self, tc_s: float, sampling_time_s: float, s1_sectors_per_s: float,
                 method: str = "tustin", limit: str = "output") -> None:
        if method not in DERIVATIVE_DISCRETISATIONS:
            raise ArgumentError("method", f"expected one of {DERIVATIVE_DISCRETISATIONS}, "
                                f"got {method!r}")
        if limit not in DERIVATIVE_LIMITS:
            raise ArgumentError("limit", f"expected one of {DERIVATIVE_LIMITS}, got {limit!r}")
        self._b, self._a = derivative_coefficients(tc_s, sampling_time_s, method)
        self._state = np.zeros(2)
        self.bound = s1_sectors_per_s
        self.method = method
        self.limit = limit
        self.reset(0.0)

    def reset(self, error_sectors: float) -> None:
        """At rest with a constant error (zero rate)."""
        self._state[:] = (error_sectors, 0.0)

    def step(self, error_sectors: float) -> tuple[float, float]:
        """One sample: (unlimited, limited) filtered error rate in sectors/s."""
        return derivative_step(self._b, self._a, self.bound, self.limit == "state",
                               float(error_sectors), self._state)


class SaturatedIntegral:
    """Integral action of eqs. (28)-(31) with input saturation S2 and output saturation S3.

    Each sample adds e_j limited to +-S2 (eq. 30) to a sum kept within +-S3 (eq. 31).  The torque
    is M_i = Ki T sum (eq. 29 read literally, ``reading="eq29"``) or M_i = Ki sum
    (``reading="per_sample"``).

    Parameters
    ----------
    ki : float
        Ki of eq. (29): N m / (sector s) for ``"eq29"``, N m / sector for ``"per_sample"``.
    sampling_time_s : float
        T (s).
    s2_sectors, s3_sectors : float
        The bounds S2 and S3 (sectors).
    reading : {"eq29", "per_sample"}
    """

    def __init__(self, ki: float, sampling_time_s: float, s2_sectors: float, s3_sectors: float,
                 reading: str = "eq29") -> None:
        if reading not in INTEGRAL_READINGS:
            raise ArgumentError("reading", f"expected one of {INTEGRAL_READINGS}, "
                                f"got {reading!r}")
        self.gain = ki * sampling_time_s if reading == "eq29" else ki
        self.s2 = s2_sectors
        self.s3 = s3_sectors
        self.reading = reading
        self._state = np.zeros(1)

    @property
    def sum_sectors(self) -> float:
        """The saturated sum of eq. (31) (sectors)."""
        return float(self._state[0])

    def reset(self) -> None:
        self._state[0] = 0.0

    def step(self, error_sectors: float) -> float:
        """Add one error sample; return M_i (N m)."""
        return integral_step(self.gain, self.s2, self.s3, float(error_sectors), self._state)
