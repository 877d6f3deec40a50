"""Vibration control of section 4.3.2 of [Trevisani 2003]: proportional feedback of detrended
link curvatures, eq. (32).

The curvature signal is detrended by subtracting the moving average of the previous n samples,
which removes the slowly varying part (gravity and motor load) and keeps the oscillation at the
link's natural frequency.
"""

from __future__ import annotations

import numpy as np

from model_builder.errors import ArgumentError

from controller.laws import detrend_reset, detrend_step


class MovingAverageDetrender:
    """Cbar_k = C_k - (1/n) sum_{j=k-n}^{k-1} C_j: a sample minus the mean of the n before it.

    Before n samples have been seen the window is filled with the value given to :meth:`reset`
    (the plant starts at rest, so its curvature was constant before the first sample).

    Parameters
    ----------
    n_samples : int
        n, the length of the window (35 in Table 3).
    """

    def __init__(self, n_samples: int) -> None:
        if n_samples < 1:
            raise ArgumentError("n_samples", f"expected an integer >= 1, got {n_samples!r}")
        self.n = int(n_samples)
        self._window = np.zeros(self.n + 1)     # [next index, n samples]
        self.reset(0.0)

    def reset(self, curvature_per_m: float) -> None:
        """Fill the window with a constant past (1/m)."""
        detrend_reset(self._window, float(curvature_per_m))

    def step(self, curvature_per_m: float) -> float:
        """Detrended value (1/m) of this sample; the sample then enters the window."""
        return detrend_step(self._window, float(curvature_per_m))


def detrend_previous_mean(curvature_per_m: np.ndarray, n_samples: int) -> np.ndarray:
    """Offline :class:`MovingAverageDetrender` over a whole record (1/m), window pre-filled with
    the first sample."""
    x = np.asarray(curvature_per_m, dtype=float)
    padded = np.concatenate([np.full(n_samples, x[0]), x])
    csum = np.concatenate([[0.0], np.cumsum(padded)])
    k = np.arange(x.size) + n_samples
    return x - (csum[k] - csum[k - n_samples]) / n_samples


def vibration_torque_nm(kc_nm2: float, sign: int, detrended_curvature_per_m: float) -> float:
    """M_ci = sign * Kci * Cbar_i, eq. (32): N m from a detrended curvature (1/m).

    ``sign`` (+1 or -1) is the one that damps in this project's curvature convention; the paper
    does not state its own convention.
    """
    return sign * kc_nm2 * detrended_curvature_per_m
