"""Frequencies measured from a response: windowed, zero-padded spectra with peak interpolation."""

from __future__ import annotations

import numpy as np

from model_builder.errors import ArgumentError
from model_builder.kinematics import LINK_NAMES
from model_builder.modal import ModalResult

# Half-width of the band searched around each linearised frequency (Hz).
BAND_HZ = 6.0


def peak_frequency(t_s: np.ndarray, y: np.ndarray, band_hz: tuple[float, float],
                   pad: int = 16) -> float:
    """Frequency (Hz) of the largest spectral peak of ``y`` inside ``band_hz``.

    The signal is detrended (linear fit removed), Hann-windowed and zero-padded ``pad`` times;
    the peak bin is refined by a parabola through the log magnitudes of its neighbours
    (exact for a Gaussian peak, within ~1e-3 of a bin for a Hann main lobe).  ``t_s`` must be
    uniformly sampled.
    """
    t_s = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    dt = float(np.mean(np.diff(t_s)))
    y = y - np.polyval(np.polyfit(t_s, y, 1), t_s)
    n = pad * y.size
    spectrum = np.abs(np.fft.rfft(y * np.hanning(y.size), n))
    freqs = np.fft.rfftfreq(n, dt)
    inside = np.flatnonzero((freqs >= band_hz[0]) & (freqs <= band_hz[1]))
    if inside.size < 3:
        raise ArgumentError("band_hz", f"expected a band holding >= 3 spectral bins, "
                            f"got {band_hz} Hz")
    k = int(inside[np.argmax(spectrum[inside])])
    if k in (inside[0], inside[-1]):
        return float(freqs[k])
    a, b, c = np.log(spectrum[k - 1:k + 2] + 1e-300)
    shift = 0.5 * (a - c) / (a - 2.0 * b + c)
    return float(freqs[k] + shift * (freqs[1] - freqs[0]))


def response_frequencies(t_s: np.ndarray, curvatures: np.ndarray, linear: ModalResult,
                         n_modes: int = 3) -> dict[str, float]:
    """Frequencies (Hz) of the first elastic modes measured in a response, by dominant link.

    Each of the first ``n_modes`` linearised modes is looked for, within +-6 Hz of its linearised
    frequency, in the curvature of the link holding most of its strain energy (``curvatures``:
    columns C1, C2, C3 in 1/m).  The linearised values only place the bands.
    """
    out = {}
    for f, shares in zip(linear.frequencies_hz[:n_modes], linear.link_shares[:n_modes]):
        link = int(np.argmax(shares))
        out[LINK_NAMES[link]] = peak_frequency(t_s, curvatures[:, link],
                                               (f - BAND_HZ, f + BAND_HZ))
    return out
