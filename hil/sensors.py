"""Where a sensor frame comes from: the rig's cards, or the signal chain applied to a simulated plant.

The loop asks a :class:`Sensors` object for the frame of each sample.  For a simulated plant,
:class:`SimulatedSensors` plays the drive (low-pass, encoder emulation) and the strain-gauge
amplifiers + ADC on the plant's :class:`~model_builder.plant.Measurement`; a rig adapter provides
the frame its cards actually read.
"""

from __future__ import annotations

import math
from typing import Protocol

from model_builder.plant import Measurement

from hil.signals import (SensorFrame, SignalConfig, encode_sensors, lowpass_coefficients,
                         lowpass_step)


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
        self._alpha_in = math.nan
        self._alpha_out = math.nan

    @property
    def drive_alpha_rad(self) -> float:
        return self._alpha_out

    def reset(self, measurement: Measurement) -> SensorFrame:
        """The plant at rest: the filter settled on its angle."""
        self._alpha_in = self._alpha_out = measurement.alpha_rad
        return encode_sensors(self._alpha_out, measurement.c1_per_m, measurement.c3_per_m,
                              self.cfg)

    def read(self, measurement: Measurement) -> SensorFrame:
        """Advance the drive's filter to this sample and return what the cards read."""
        self._filter(measurement.alpha_rad)
        return encode_sensors(self._alpha_out, measurement.c1_per_m, measurement.c3_per_m,
                              self.cfg)

    def _filter(self, alpha_rad: float) -> None:
        """One sampling interval of the drive's low-pass, its input ramping to ``alpha_rad``."""
        self._alpha_out = lowpass_step(self.coefficients, self._alpha_out, self._alpha_in,
                                       alpha_rad)
        self._alpha_in = alpha_rad
