"""The response-frequency estimator against synthetic signals of known frequency."""

import numpy as np
import pytest

from model_builder.errors import ArgumentError
from validation.spectra import peak_frequency


def test_damped_sum_of_modes_is_resolved_to_a_hundredth_of_a_percent():
    t = np.arange(750) * 2e-3
    y = (np.exp(-2.0 * t) * np.sin(2 * np.pi * 35.71 * t)
         + 0.5 * np.exp(-5.0 * t) * np.sin(2 * np.pi * 75.75 * t + 1.0)
         + 0.3 * np.sin(2 * np.pi * 2.0 * t) + 0.01 * t)
    assert peak_frequency(t, y, (30, 40)) == pytest.approx(35.71, rel=1e-4)
    assert peak_frequency(t, y, (70, 80)) == pytest.approx(75.75, rel=1e-4)


def test_too_narrow_band_is_refused():
    t = np.arange(100) * 2e-3
    with pytest.raises(ArgumentError, match="band_hz"):
        peak_frequency(t, np.sin(t), (10.0, 10.01), pad=1)
