"""Modal results shared by both engines: frequencies and which link each mode lives in."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from model_builder.kinematics import LINK_NAMES

RIGID_CUTOFF_HZ = 1.0


@dataclass(frozen=True)
class ModalResult:
    """Linearised modes about a static equilibrium.

    Attributes
    ----------
    model : str
        ``"erls"`` or ``"exudyn"``.
    alpha_rad : float
        Measured crank angle of the equilibrium.
    crank : str
        ``"free"`` (motor torque held constant: the controlled case) or ``"locked"``.
    frequencies_hz : ndarray
        Elastic natural frequencies, ascending (modes below 1 Hz are rigid and excluded).
    link_shares : ndarray, shape (n_modes, 3)
        Share of each mode's strain energy in crank, coupler, follower.
    rigid_rate_1_per_s : float
        Growth rate of the rigid saddle mode (crank free), NaN when locked or stable.
    """

    model: str
    alpha_rad: float
    crank: str
    frequencies_hz: np.ndarray
    link_shares: np.ndarray
    rigid_rate_1_per_s: float

    def link_frequencies(self) -> dict[str, float]:
        """Lowest frequency (Hz) of a mode dominated (largest strain-energy share) by each link."""
        out = {}
        dominant = np.argmax(self.link_shares, axis=1)
        for j, name in enumerate(LINK_NAMES):
            hits = np.flatnonzero(dominant == j)
            out[name] = float(self.frequencies_hz[hits[0]]) if hits.size else math.nan
        return out

    def as_json(self, n_modes: int) -> dict:
        """The ``twin modes --json`` object."""
        return {"model": self.model, "alpha_deg": math.degrees(self.alpha_rad),
                "crank": self.crank,
                "frequencies_hz": [float(f) for f in self.frequencies_hz[:n_modes]],
                "links": self.link_frequencies(),
                "rigid_rate_1_per_s": self.rigid_rate_1_per_s}


def solve_modes(mass: np.ndarray, stiffness: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Generalised eigenproblem K phi = w^2 M phi (K may be non-symmetric).

    Returns elastic frequencies (Hz, ascending), their real mode shapes (columns), and the rigid
    saddle rate (1/s; NaN if there is none).
    """
    lam, vec = scipy.linalg.eig(stiffness, mass)
    lam = lam.real
    cutoff = (2.0 * math.pi * RIGID_CUTOFF_HZ) ** 2
    elastic = np.flatnonzero(lam > cutoff)
    order = elastic[np.argsort(lam[elastic])]
    shapes = vec[:, order]
    # Real shapes: rotate each complex vector so that its largest entry is real.
    peak = shapes[np.argmax(np.abs(shapes), axis=0), np.arange(shapes.shape[1])]
    shapes = (shapes * (np.conj(peak) / np.abs(peak))).real
    negative = lam[lam < -1e-9]
    rate = math.sqrt(-negative.min()) if negative.size else math.nan
    return np.sqrt(lam[order]) / (2.0 * math.pi), shapes, rate
