"""Streaming detectors of the divergence monitor: CUSUM and a vibration-frequency tracker."""

from __future__ import annotations

from collections import deque

import numpy as np


class Cusum:
    """Two-sided CUSUM of a unit-variance signal: alarms when either sum passes ``threshold``."""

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


class FrequencyTracker:
    """The vibration frequency of one gauge after each excitation, against the twin's mode.

    After a torque jump (an excitation), ``window_s`` of the measured curvature is analysed
    (linear trend removed, Hann window, zero padding, parabolic peak interpolation) in a band of
    +-25 % around the twin's mode; a peak counts when it stands ``prominence`` times above the
    band's median.
    """

    def __init__(self, tick_s: float, window_s: float = 0.3, prominence: float = 3.0) -> None:
        self.n = int(round(window_s / tick_s))
        self.tick_s = tick_s
        self.prominence = prominence
        self.samples: deque[float] = deque(maxlen=self.n)
        self.remaining = -1

    def excite(self) -> None:
        """An excitation happened now: measure once the window has filled."""
        self.remaining = self.n

    def abandon(self) -> None:
        """Forget the samples and any measurement in progress (the signal was interrupted)."""
        self.samples.clear()
        self.remaining = -1

    def update(self, curvature: float, twin_hz: float, n_ticks: int = 1) -> float | None:
        """Feed the sample ``n_ticks`` ticks after the last one (the frames between were not
        seen: superseded or lost), the ticks between filled by linear interpolation so the
        window keeps its time axis; returns (measured / twin) frequency when a measurement
        completes."""
        last = self.samples[-1] if self.samples else curvature
        ratio = None
        for j in range(1, n_ticks + 1):
            ratio = self._sample(last + (curvature - last) * j / n_ticks, twin_hz) or ratio
        return ratio

    def _sample(self, curvature: float, twin_hz: float) -> float | None:
        self.samples.append(curvature)
        if self.remaining < 0:
            return None
        self.remaining -= 1
        if self.remaining > 0 or len(self.samples) < self.n:
            return None
        self.remaining = -1
        y = np.asarray(self.samples)
        t = np.arange(y.size) * self.tick_s
        y = y - np.polyval(np.polyfit(t, y, 1), t)
        pad = 16 * y.size
        spectrum = np.abs(np.fft.rfft(y * np.hanning(y.size), pad))
        freqs = np.fft.rfftfreq(pad, self.tick_s)
        band = np.flatnonzero((freqs > 0.75 * twin_hz) & (freqs < 1.25 * twin_hz))
        k = int(band[np.argmax(spectrum[band])])
        if spectrum[k] < self.prominence * np.median(spectrum[band]) or k in (band[0], band[-1]):
            return None
        a, b, c = np.log(spectrum[k - 1:k + 2] + 1e-300)
        peak = freqs[k] + 0.5 * (a - c) / (a - 2.0 * b + c) * (freqs[1] - freqs[0])
        return float(peak / twin_hz)
