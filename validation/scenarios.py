"""Open-loop torque programmes shared by tests, benchmarks and validation."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RockingTorque:
    """Holding torque plus a sinusoid that rocks the crank about its equilibrium.

    tau(t) = hold + A sin(2 pi f t + phi),  phi = -atan(2 pi f / lambda).

    Under a constant torque the equilibrium is a saddle with rigid rate ``lambda`` (1/s): a
    sinusoid started from rest excites the growing mode exp(lambda t) with a weight proportional
    to omega cos(phi) + lambda sin(phi), which this phase cancels, so the crank rocks about the
    equilibrium instead of drifting into a toggle position.  A stable equilibrium (``lambda`` NaN)
    takes phi = 0.

    Attributes
    ----------
    hold_nm : float
        Static holding torque (N m).
    amplitude_nm : float
    frequency_hz : float
    rigid_rate_1_per_s : float
    """

    hold_nm: float
    amplitude_nm: float = 0.2
    frequency_hz: float = 2.0
    rigid_rate_1_per_s: float = math.nan

    @property
    def phase_rad(self) -> float:
        if math.isnan(self.rigid_rate_1_per_s):
            return 0.0
        return -math.atan2(2.0 * math.pi * self.frequency_hz, self.rigid_rate_1_per_s)

    def __call__(self, t_s: float) -> float:
        """Torque (N m) at time ``t_s``."""
        return self.hold_nm + self.amplitude_nm * math.sin(
            2.0 * math.pi * self.frequency_hz * t_s + self.phase_rad)
