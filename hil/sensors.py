"""Where a sensor frame comes from: the rig's cards, or the signal chain applied to a simulated plant.

The loop asks a :class:`Sensors` object for the frame of each sample.  For a simulated plant,
:class:`SimulatedSensors` plays the drive (low-pass, encoder emulation) and the strain-gauge
amplifiers + ADC on the plant's :class:`~model_builder.plant.Measurement`; a rig adapter provides
the frame its cards actually read.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from model_builder.plant import Measurement

from hil.signals import (D_IN, D_OUT, O_ADC1, O_ADC3, O_COUNT, SensorFrame, SignalConfig,
                         cards_k, chain_parameters, drive_filter_k, lowpass_coefficients)


class Sensors(Protocol):
    """The source of the loop's sensor frames."""

    @property
    def drive_alpha_rad(self) -> float:
        """The drive's filtered crank angle before quantisation (rad), NaN when not known."""
        ...

    def reset(self, measurement: Measurement) -> SensorFrame: ...

    def read(self, measurement: Measurement) -> SensorFrame: ...


class SimulatedSensors:
    """The drive's low-pass + encoder emulation and the strain-gauge ADC on a simulated plant.

    Parameters
    ----------
    cfg : SignalConfig
    sampling_time_s : float
        The loop's T, at which the drive's continuous low-pass is sampled.
    """

    def __init__(self, cfg: SignalConfig, sampling_time_s: float) -> None:
        self.cfg = cfg
        self.coefficients = lowpass_coefficients(cfg.lowpass_rad_per_s, sampling_time_s,
                                                 cfg.lowpass_discretisation)
        self.parameters = chain_parameters(cfg, sampling_time_s)
        # The drive filter's input and output (rad) and the unwrapped sectors (hil.signals D_*).
        self.state = np.array([math.nan, math.nan, 0.0])
        self._cards = np.zeros(8)
        # Load the compiled chain now, on scratch arrays, not in the first sample of a run.
        drive_filter_k(self.parameters, np.zeros(3), 0.0)
        cards_k(self.parameters, 0.0, 0.0, 0.0, np.zeros(8))

    @property
    def drive_alpha_rad(self) -> float:
        return float(self.state[D_OUT])

    def reset(self, measurement: Measurement) -> SensorFrame:
        """The plant at rest: the filter settled on its angle."""
        self.state[D_IN] = self.state[D_OUT] = measurement.alpha_rad
        return self._frame(measurement)

    def read(self, measurement: Measurement) -> SensorFrame:
        """Advance the drive's filter to this sample and return what the cards read."""
        self._filter(measurement.alpha_rad)
        return self._frame(measurement)

    def _filter(self, alpha_rad: float) -> None:
        """One sampling interval of the drive's low-pass, its input ramping to ``alpha_rad``."""
        drive_filter_k(self.parameters, self.state, float(alpha_rad))

    def _frame(self, measurement: Measurement) -> SensorFrame:
        out = self._cards
        cards_k(self.parameters, self.state[D_OUT], float(measurement.c1_per_m),
                float(measurement.c3_per_m), out)
        return SensorFrame(int(out[O_COUNT]), int(out[O_ADC1]), int(out[O_ADC3]))
