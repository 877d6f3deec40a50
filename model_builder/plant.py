"""The Plant protocol and the Measurement every plant speaks (ERLS, Exudyn, the rig adapter).

The control loop sees only this: it resets a plant to a static equilibrium, then advances it one
zero-order-hold torque interval at a time and reads what the sensors would see.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, eq=False)
class Measurement:
    """What the sensors of the linkage see at one instant (SI units).

    Attributes
    ----------
    t_s : float
        Time since the last reset (s).
    alpha_rad : float
        Crank angle at joint A, alpha = q + elastic rotation at A (rad, counter-clockwise from +x).
    c1_per_m, c2_per_m, c3_per_m : float
        Link curvatures (1/m) at the gauge stations: crank 40 % from A, coupler and follower
        midpoints; positive when the link bends towards its counter-clockwise side (the local +y
        of the link directed A->B, B->C, D->C).
    link_points_m : tuple of ndarray
        Deformed positions (m) of points along crank, coupler, follower, each of shape (k, 2),
        for drawing.
    """

    t_s: float
    alpha_rad: float
    c1_per_m: float
    c2_per_m: float
    c3_per_m: float
    link_points_m: tuple[np.ndarray, ...] = field(default=())

    @property
    def curvatures_per_m(self) -> tuple[float, float, float]:
        return (self.c1_per_m, self.c2_per_m, self.c3_per_m)


@runtime_checkable
class Plant(Protocol):
    """A flexible four-bar that a discrete controller can drive.

    ``reset`` puts the plant at rest at static equilibrium with the crank at ``alpha0_rad`` under
    gravity (the motor holding it) and returns the measurement there; ``holding_torque_nm`` is the
    motor torque of that equilibrium.  ``advance`` holds ``torque_nm`` (N m, counter-clockwise on
    the crank) for ``dt_s`` seconds and returns the measurement at the end of the interval.
    """

    name: str

    @property
    def holding_torque_nm(self) -> float: ...

    def reset(self, alpha0_rad: float) -> Measurement: ...

    def advance(self, torque_nm: float, dt_s: float) -> Measurement: ...
