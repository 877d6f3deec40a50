"""What a study measures beyond Table 4: the torque the controller asked for, and limit cycles.

A *limit cycle* here is an oscillation the run ends in instead of coming to rest: the crank
hunting about its final position (at least two periods in the last :data:`WINDOW_S` of the run,
above the encoder's one-sector dither, not decaying), or a link still vibrating when the run
ends (its detrended curvature not decayed, :func:`twin.loop.metrics.curvature_decay_s` NaN).  A slow
creep towards the target (the integral action finishing its work) is not one: the crank angle is
detrended by a straight line over the window first.
"""

from __future__ import annotations

import math

import numpy as np

WINDOW_S = 0.4                  # the end of the run examined (s)
HYSTERESIS_SECTORS = 2.0        # beyond the +-1 sector quantisation dither of the encoder
MIN_CROSSINGS = 4               # two full periods
DECAY_RATIO = 0.5               # amplitude of the last half over the first: below it, decaying


def band_crossings(residual: np.ndarray, half_band: float) -> int:
    """How often ``residual`` goes from above ``+half_band`` to below ``-half_band`` or back."""
    side = np.sign(residual) * (np.abs(residual) > half_band)
    side = side[side != 0]
    return int(np.count_nonzero(np.diff(side)))


def sustained_oscillation(t_s: np.ndarray, y: np.ndarray, half_band: float,
                          window_s: float = WINDOW_S) -> bool:
    """True if ``y`` oscillates through ``+-half_band`` about its linear trend at least
    :data:`MIN_CROSSINGS` times over the last ``window_s`` and does not decay there."""
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    sel = t >= t[-1] - window_s
    if np.count_nonzero(sel) < 8:
        return False
    tw, yw = t[sel], y[sel]
    residual = yw - np.polyval(np.polyfit(tw - tw[0], yw, 1), tw - tw[0])
    if band_crossings(residual, half_band) < MIN_CROSSINGS:
        return False
    half = residual.size // 2
    first, last = np.ptp(residual[:half]), np.ptp(residual[half:])
    return bool(last >= DECAY_RATIO * first)


def limit_cycle(t_s: np.ndarray, alpha_rad: np.ndarray, sectors_per_rev: int,
                c1_decay_s: float, c3_decay_s: float) -> bool:
    """The run ends in a limit cycle: the crank hunting, or a link vibration not decayed.

    Parameters
    ----------
    t_s, alpha_rad : ndarray
        The run's ticks and the crank angle (rad).
    sectors_per_rev : int
        The encoder's resolution (the hunting threshold is in its sectors).
    c1_decay_s, c3_decay_s : float
        The curvature decay times of the run (NaN: not decayed by its end).
    """
    sectors = np.asarray(alpha_rad, float) * sectors_per_rev / (2.0 * math.pi)
    hunting = sustained_oscillation(t_s, sectors, HYSTERESIS_SECTORS)
    return hunting or math.isnan(c1_decay_s) or math.isnan(c3_decay_s)
