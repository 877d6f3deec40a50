"""The monitor's streaming detectors against their arithmetic: when a CUSUM alarms, what
frequency the tracker reads (twin.lockstep.detectors, twin.lockstep.frequency)."""

import math

import numpy as np
import pytest

from twin.lockstep.detectors import Cusum
from twin.lockstep.frequency import FrequencyTracker


@pytest.mark.parametrize("mean, drift, threshold, n_alarm", [
    (4.0, 1.0, 60.0, 21),        # the built-in spec's drift and threshold: 60 / 3 = 20 samples
    (4.0, 2.0, 60.0, 31),        # twice the drift: 60 / 2 = 30
    (4.0, 1.0, 120.0, 41),       # twice the threshold: 120 / 3 = 40
    (-4.0, 1.0, 60.0, 21),       # the lower sum, the same
])
def test_cusum_alarms_when_the_drift_corrected_sum_passes_the_threshold(mean, drift, threshold,
                                                                        n_alarm):
    """A constant mean mu > k in unit-noise units climbs by mu - k a sample: the alarm comes
    at the first n with n (mu - k) > h (Page 1954), on the side of the shift; a shift within
    the drift never alarms."""
    cusum = Cusum(drift, threshold)
    alarms = [cusum.update(mean) for _ in range(n_alarm)]
    assert alarms[:-1] == [0] * (n_alarm - 1)
    assert alarms[-1] == math.copysign(1, mean)
    cusum.reset()
    assert all(cusum.update(math.copysign(drift, mean)) == 0 for _ in range(10 * n_alarm))


def _ringing(f_hz: float, tick_s: float, n: int) -> np.ndarray:
    t = np.arange(n) * tick_s
    return 0.02 + 0.3 * t + 1e-3 * np.exp(-2.0 * t) * np.sin(2 * math.pi * f_hz * t + 0.4)


@pytest.mark.parametrize("ratio", [0.93, 1.0, 1.071])
def test_frequency_tracker_reads_the_ringing_frequency_against_the_twins(ratio):
    """A decaying ring on a ramp (the trend is removed) after an excitation: the window's
    Hann spectrum peak, interpolated between bins (0.21 Hz apart at 16x zero padding), gives
    the frequency to 0.05 % of the twin's 36 Hz -- a quarter of the half-bin a peak without
    interpolation (or with it the wrong way) could be off."""
    tick, twin_hz = 2e-3, 36.0
    tracker = FrequencyTracker(tick)
    tracker.excite()
    readings = [tracker.update(c, twin_hz) for c in _ringing(ratio * twin_hz, tick, tracker.n)]
    assert readings[:-1] == [None] * (tracker.n - 1)
    assert readings[-1] == pytest.approx(ratio, abs=5e-4)


def test_frequency_tracker_reads_nothing_without_a_peak_or_outside_its_band():
    tick, twin_hz = 2e-3, 36.0
    rng = np.random.default_rng(5)
    for signal in (1e-4 * rng.standard_normal(150), _ringing(1.4 * twin_hz, tick, 150)):
        tracker = FrequencyTracker(tick)
        tracker.excite()
        assert [tracker.update(c, twin_hz) for c in signal] == [None] * 150
