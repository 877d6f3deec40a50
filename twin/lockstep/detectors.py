"""Streaming detectors of the divergence monitor: one-frame spikes, CUSUM on persistent shifts,
and the torque disturbance held beyond a threshold.

Each works on residuals already taken from their expected values (:mod:`twin.lockstep.baseline`)
and scaled by their noise levels (:mod:`twin.lockstep.noise`); each is a small object with its
thresholds as attributes, so that it can be checked alone.
"""

from __future__ import annotations

import math


class Cusum:
    """Two-sided CUSUM (Page 1954) of a unit-variance signal: alarms when either sum passes
    ``threshold``; ``drift`` is subtracted per sample (a shift smaller than it never alarms, a
    shift of m > drift alarms after about threshold / (m - drift) samples)."""

    def __init__(self, drift: float, threshold: float) -> None:
        self.drift = drift
        self.threshold = threshold
        self.up = self.down = 0.0

    def reset(self) -> None:
        self.up = self.down = 0.0

    def update(self, z: float) -> int:
        """+1 / -1 when the upper / lower sum alarms this sample, else 0."""
        self.up = max(0.0, self.up + z - self.drift)
        self.down = max(0.0, self.down - z - self.drift)
        if self.up > self.threshold:
            return 1
        if self.down > self.threshold:
            return -1
        return 0


class SpikeDetector:
    """One frame far out: ``|e| > n_sigma * sigma + WIDENING * g * excitation``.

    ``sigma`` is the channel's noise level, ``g * excitation`` the model error the excitation
    brings (:class:`~twin.lockstep.noise.NoiseLevels`): a spike is a jump far beyond the noise
    *plus* a margin over the model error of the moment, not a multiple of that model error (the
    crank angle's residual stays within 4 sectors through a move, the encoder's miscount of 20 is
    a spike then too).
    """

    WIDENING = 3.0

    def __init__(self, n_sigma: float) -> None:
        self.n_sigma = n_sigma

    def limit(self, sigma: float, model_error: float) -> float:
        """The level a frame must pass (the channel's unit)."""
        return self.n_sigma * sigma + self.WIDENING * model_error

    def fires(self, e: float, sigma: float, model_error: float) -> bool:
        return abs(e) > self.limit(sigma, model_error)


class TorqueDetector:
    """The torque disturbance off its expected value by more than ``threshold_nm`` (widened in
    quadrature by the model error of the moment) for ``hold_s``; :meth:`update` returns the
    time the departure began once it has lasted that long."""

    def __init__(self, threshold_nm: float, hold_s: float) -> None:
        self.threshold_nm = threshold_nm
        self.hold_s = hold_s
        self._since: float | None = None

    def reset(self) -> None:
        self._since = None

    def update(self, t: float, deviation_nm: float, model_error_nm: float = 0.0
               ) -> float | None:
        if abs(deviation_nm) < math.hypot(self.threshold_nm, model_error_nm):
            self._since = None
            return None
        if self._since is None:
            self._since = t
        return self._since if t - self._since >= self.hold_s - 1e-9 else None
