"""What the first second of a run teaches the monitor: each residual's noise level and how far
model error widens it with the excitation.

The residuals (crank angle in whole encoder sectors, C1 and C3 in 1/m, the torque disturbance in
N m) are quantised and noisy; on top of that, model error grows with excitation: a torque jump of
the derivative kick rings the rig's 200 Hz second crank mode, 0.5 % off the twin's, for ~40 ms.
So each channel's level is ``sqrt(sigma^2 + (g e)^2)``, with ``sigma`` the robust spread of the
quiet frames (median absolute deviation, floored at the quantisation), ``e`` a decaying memory of
torque increments (N m, :class:`Excitation`) and ``g`` learned on the same frames (the 99th
percentile of the excess per unit excitation, with a margin of 1.5).  The CUSUM works on an
average over a few frames, whose spread is learned too (it is 1/sqrt(n) only for white noise;
quantisation and model error are not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.loop.configuration import MonitorSettings

QUIET_EXCITATION_NM = 0.05
"""Excitation (N m) below which a frame is quiet for the noise levels."""
BUSY_EXCITATION_NM = 0.2
"""Excitation (N m) above which a frame teaches the widening; a torque jump this large is an
excitation for the frequency trackers."""
GAIN_MARGIN = 1.5


@dataclass
class NoiseLevels:
    """Per residual (alpha, C1, C3, torque): noise level, widening per N m of excitation, and
    the spread of the normalised average the CUSUM reads (alpha, C1, C3)."""

    sigma: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    gain: np.ndarray = field(default_factory=lambda: np.zeros(4))
    averaged_sigma: np.ndarray = field(default_factory=lambda: np.ones(3))

    @property
    def learned(self) -> bool:
        return not np.isnan(self.sigma).all()

    def widened(self, excitation_nm: float) -> np.ndarray:
        """Each channel's level at ``excitation_nm``: sqrt(sigma^2 + (g e)^2)."""
        return np.sqrt(self.sigma**2 + (self.gain * excitation_nm) ** 2)


class Excitation:
    """A decaying memory of torque increments (N m): the largest recent jump, decaying with
    ``memory_s``; a jump above :data:`BUSY_EXCITATION_NM` after a quiet spell starts an
    excitation, whose direction is the jump's sign."""

    def __init__(self, memory_s: float, tick_s: float) -> None:
        self.decay = math.exp(-tick_s / memory_s)
        self.level = 0.0
        self.sign = 0.0
        self._last = math.nan

    def update(self, torque_nm: float) -> bool:
        """Take this frame's applied torque; True when it is a jump that excites the links."""
        jump = 0.0 if math.isnan(self._last) else abs(torque_nm - self._last)
        quiet_before = self.level < BUSY_EXCITATION_NM
        if jump > BUSY_EXCITATION_NM and quiet_before:
            self.sign = math.copysign(1.0, torque_nm - self._last)
        self.level = max(jump, self.level * self.decay)
        self._last = torque_nm
        return jump > BUSY_EXCITATION_NM


def learn_noise(residuals: np.ndarray, excitation: np.ndarray, settings: MonitorSettings
                ) -> NoiseLevels:
    """Noise levels from the first frames: ``residuals`` (n, 4) taken from their medians,
    ``excitation`` (n,) the excitation memory at each (N m)."""
    floor = np.array(settings.noise_floor)
    quiet = excitation < QUIET_EXCITATION_NM
    sample = residuals[quiet] if quiet.sum() > 20 else residuals
    med = np.median(sample, axis=0)
    levels = NoiseLevels()
    levels.sigma = np.maximum(1.4826 * np.median(np.abs(sample - med), axis=0), floor)
    busy = excitation > BUSY_EXCITATION_NM
    if busy.any():
        excess = np.abs(residuals[busy] - med) / excitation[busy, None]
        levels.gain = GAIN_MARGIN * np.percentile(excess, 99, axis=0)
    z = (residuals - med) / np.sqrt(levels.sigma**2 + (levels.gain * excitation[:, None]) ** 2)
    for j, n in enumerate(settings.average_ticks):
        if z.shape[0] < 4 * n:
            continue
        m = np.convolve(z[:, j], np.ones(n) / n, mode="valid")
        q = quiet[n - 1:]
        m = m[q] if q.sum() > 20 else m
        levels.averaged_sigma[j] = max(1.4826 * np.median(np.abs(m - np.median(m))),
                                       1.0 / math.sqrt(n))
    return levels
