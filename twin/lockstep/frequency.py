"""The follower's vibration frequency after each excitation, against the twin's mode.

:class:`FrequencyTracker` measures one gauge's ringing frequency after a torque jump;
:class:`FrequencyWatch` judges the measurements: the first :data:`LEARN_EXCITATIONS` of each
direction (a step up ends at another pose than a step down) set the nominal ratio to the twin's
mode at that pose -- vibration control shifts the closed-loop frequencies from the open-loop
modes (measured here 0.87 for the follower), and an uncalibrated twin's mode is off by its
model's error, both learned, not judged -- and later ones are judged by the median of the last
:data:`LEARN_EXCITATIONS` like excitations against it.  A stiffness change diagnosed otherwise
(a static shift) re-baselines the nominal ratio by its estimate (:meth:`FrequencyWatch.rebase`),
so that the same change is not reported again from its frequency.
"""

from __future__ import annotations

from collections import deque

import numpy as np

LEARN_EXCITATIONS = 3
"""Excitations of each direction whose frequencies set the gauge's nominal ratio."""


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


class FrequencyWatch:
    """Judge one gauge's measured frequency ratios, per excitation direction (see the module).

    Parameters
    ----------
    tolerance : float
        Relative change of the ratio that counts (``[monitor] frequency_tolerance``), widened
        to three times the learned spread of the direction's first excitations.
    """

    def __init__(self, tolerance: float) -> None:
        self.tolerance = tolerance
        self.nominal: dict[float, tuple[float, float]] = {}
        self._seen: dict[float, list[float]] = {}
        self._recent: dict[float, deque[float]] = {}
        self._off: set[float] = set()

    def judge(self, ratio: float, direction: float) -> tuple[float, float] | None:
        """Take one measurement; (change, tolerance) the first time the median of the last
        like excitations leaves the tolerance, else None."""
        seen = self._seen.setdefault(direction, [])
        if len(seen) < LEARN_EXCITATIONS:
            seen.append(ratio)
            if len(seen) == LEARN_EXCITATIONS:
                self.nominal[direction] = (float(np.median(seen)), float(np.ptp(seen)))
            return None
        recent = self._recent.setdefault(direction, deque(maxlen=LEARN_EXCITATIONS))
        recent.append(ratio)
        nominal, spread = self.nominal[direction]
        change = float(np.median(recent)) / nominal - 1.0
        tolerance = max(self.tolerance, 3.0 * spread / nominal)
        if abs(change) <= tolerance:
            self._off.discard(direction)
            return None
        if len(recent) == recent.maxlen and direction not in self._off:
            self._off.add(direction)
            return change, tolerance
        return None

    def rebase(self, factor: float) -> None:
        """A change of the link's frequency by ``factor`` was diagnosed: it is the new nominal
        (learned ratios scaled, the recent ones forgotten)."""
        self.nominal = {d: (n * factor, s * factor) for d, (n, s) in self.nominal.items()}
        self._seen = {d: [r * factor for r in seen] for d, seen in self._seen.items()}
        self._recent.clear()
        self._off.clear()
