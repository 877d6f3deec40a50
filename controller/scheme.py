"""The complete control scheme of Fig. 4 of [Trevisani 2003]: every regulator summed into one motor
torque per sample, every term reported.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from model_builder.errors import AssemblyError
from model_builder.spec import LinkageSpec

from controller.config import ControllerConfig
from controller.laws import (N_TERMS, controller_parameters, controller_reset, controller_state,
                             controller_step)


class TorqueTerms(NamedTuple):
    """One sample of the controller: its signals and every torque contribution.

    An immutable record built once per sample: a named tuple (0.6 us to build against a frozen
    dataclass's 3.9 us, on the lockstep host's 2 ms budget); ``TorqueTerms._fields`` names the
    fields in order, ``terms._asdict()`` maps them.

    Attributes
    ----------
    reference_sectors, measured_sectors, error_sectors : float
        Crank-angle reference, measurement and position error e (encoder sectors).
    rate_sectors_per_s, rate_limited_sectors_per_s : float
        Filtered error rate through D(s), before and after the S1 limit (eqs. 24-26).
    integral_sum_sectors : float
        The saturated sum of eq. (31).
    c1_detrended_per_m, c3_detrended_per_m : float
        Cbar_1, Cbar_3 (1/m).
    proportional_nm, derivative_nm, integral_nm, gravity_nm, vibration_c1_nm, vibration_c3_nm
        M_p, M_d, M_i, the gravity compensator and M_c1, M_c3 (N m).
    total_unlimited_nm, total_nm : float
        Their sum, and the sum limited to the motor's torque (N m).
    """

    reference_sectors: float
    measured_sectors: float
    error_sectors: float
    rate_sectors_per_s: float
    rate_limited_sectors_per_s: float
    integral_sum_sectors: float
    c1_detrended_per_m: float
    c3_detrended_per_m: float
    proportional_nm: float
    derivative_nm: float
    integral_nm: float
    gravity_nm: float
    vibration_c1_nm: float
    vibration_c3_nm: float
    total_unlimited_nm: float
    total_nm: float

    @property
    def saturated(self) -> bool:
        return self.total_nm != self.total_unlimited_nm


class PaperController:
    """Position (PID-like + gravity compensation) and vibration control of section 4.3.

    One compiled call per sample (:func:`controller.laws.controller_step`, the same function
    the compiled simulation loop calls) over the arrays :attr:`parameters` and :attr:`state`.

    Parameters
    ----------
    config : ControllerConfig
        Gains (Table 3) and the interpretation choices.
    spec : LinkageSpec
        The linkage whose rigid kinetostatics give the gravity compensator.
    """

    def __init__(self, config: ControllerConfig, spec: LinkageSpec) -> None:
        self.config = config
        self.spec = spec
        self.parameters = controller_parameters(config, spec)
        self.state = controller_state(config.n_detrend_samples)
        self.terms = np.zeros(N_TERMS)
        # Load the compiled step now, on a scratch state, not in the first sample of a run.
        controller_step(self.parameters, self.state.copy(), 0.0, 0.0, 0.0, 0.0, 0.0,
                        self.terms.copy())

    def reset(self, reference_sectors: float, measured_sectors: float, c1_per_m: float,
              c3_per_m: float) -> None:
        """Start at rest: constant error, empty integral, constant past curvatures."""
        controller_reset(self.parameters, self.state, float(reference_sectors),
                         float(measured_sectors), float(c1_per_m), float(c3_per_m))

    def step(self, reference_sectors: float, measured_sectors: float, measured_alpha_rad: float,
             c1_per_m: float, c3_per_m: float) -> TorqueTerms:
        """One sample -> motor torque.

        Parameters
        ----------
        reference_sectors, measured_sectors : float
            Crank-angle reference and measurement in encoder sectors (the regulator's units).
        measured_alpha_rad : float
            The same measurement in rad, for the gravity compensator (the signal chain converts
            it; the controller does not know the encoder's resolution).
        c1_per_m, c3_per_m : float
            Measured curvatures (1/m).

        Raises
        ------
        AssemblyError
            If the linkage cannot close at the measured angle (no gravity torque there).
        """
        total = controller_step(self.parameters, self.state, float(reference_sectors),
                                float(measured_sectors), float(measured_alpha_rad),
                                float(c1_per_m), float(c3_per_m), self.terms)
        if math.isnan(total):
            raise AssemblyError(f"the linkage cannot assemble at crank angle "
                                f"{math.degrees(measured_alpha_rad):.3f} deg")
        terms = self.terms.tolist()
        terms[0], terms[1] = reference_sectors, measured_sectors
        return TorqueTerms(*terms)
