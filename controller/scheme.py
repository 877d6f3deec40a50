"""The complete control scheme of Fig. 4 of [Trevisani 2003]: every regulator summed into one motor
torque per sample, every term reported.
"""

from __future__ import annotations

from dataclasses import dataclass

from model_builder.spec import LinkageSpec

from controller.config import ControllerConfig
from controller.position import (DerivativeFilter, SaturatedIntegral, clip,
                                 gravity_compensation_nm, position_error_sectors,
                                 proportional_nm)
from controller.vibration import MovingAverageDetrender, vibration_torque_nm


@dataclass(frozen=True)
class TorqueTerms:
    """One sample of the controller: its signals and every torque contribution.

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
        c = config
        self.derivative = DerivativeFilter(c.tc_s, c.sampling_time_s, c.s1_sectors_per_s,
                                           c.derivative_discretisation, c.derivative_limit)
        self.integral = SaturatedIntegral(c.ki_nm_per_sector_s, c.sampling_time_s, c.s2_sectors,
                                          c.s3_sectors, c.integral_reading)
        self.detrend_c1 = MovingAverageDetrender(c.n_detrend_samples)
        self.detrend_c3 = MovingAverageDetrender(c.n_detrend_samples)

    def reset(self, reference_sectors: float, measured_sectors: float, c1_per_m: float,
              c3_per_m: float) -> None:
        """Start at rest: constant error, empty integral, constant past curvatures."""
        self.derivative.reset(position_error_sectors(reference_sectors, measured_sectors))
        self.integral.reset()
        self.detrend_c1.reset(c1_per_m)
        self.detrend_c3.reset(c3_per_m)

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
        """
        c = self.config
        e = position_error_sectors(reference_sectors, measured_sectors)
        rate, rate_limited = self.derivative.step(e)
        m_p = proportional_nm(c.kp_nm_per_sector, e)
        m_d = c.kd_nm_s_per_sector * rate_limited                       # eq. (25)
        m_i = self.integral.step(e)
        m_g = gravity_compensation_nm(self.spec, measured_alpha_rad)
        cbar1 = self.detrend_c1.step(c1_per_m)
        cbar3 = self.detrend_c3.step(c3_per_m)
        m_c1 = vibration_torque_nm(c.kc1_nm2, c.vibration_sign_c1, cbar1)
        m_c3 = vibration_torque_nm(c.kc3_nm2, c.vibration_sign_c3, cbar3)
        total = m_p + m_d + m_i + m_g + m_c1 + m_c3
        return TorqueTerms(reference_sectors, measured_sectors, e, rate, rate_limited,
                           self.integral.sum_sectors, cbar1, cbar3, m_p, m_d, m_i, m_g, m_c1,
                           m_c3, total, clip(total, c.torque_limit_nm))
