"""The lockstep twin: an observer that predicts every rig frame and is corrected by it.

A twin fed only the rig's torque cannot stay with the rig: the rest pose is a saddle (rigid rate
~1.5 1/s), so any model error grows like exp(1.5 t).  The twin is therefore a Kalman filter
around the full nonlinear ERLS model:

* **predict**: the ERLS plant advances one tick of T under the torque the rig reports it applied
  (its DAC code, through the same conversion the drive uses) plus the estimated torque
  disturbance ``d`` (N m); the drive's low-pass runs on the twin's crank angle exactly as the
  rig's (:func:`hil.signals.lowpass_step`), so the prediction is compared like for like;
* **correct**: the innovation ``nu = measured - predicted`` (crank angle in rad after the drive
  filter, C1 and C3 in 1/m) moves the ERLS state, ``d`` and the filter state by a Kalman gain.

The gain is the steady-state gain of the ERLS model *linearised about the current pose*
(:mod:`twin.observer_gains`), interpolated in the measured crank angle.  Why this
filter: the full nonlinear model predicts (large motions, Coriolis and centripetal terms), a
Jacobian per tick would cost ~50 extra ERLS ticks, and the linearised gain changes slowly with
the pose; the torque-disturbance state makes a torque error (friction beyond the spec's
``[motor]`` table, which the ERLS plant applies itself, a drive gain fault, a heavier tip) a
signal of its own instead of a bias on every channel.

When the rig's drive is disabled its brake holds the crank: the twin then re-initialises at the
rig's measured angle each frame (nothing to predict).  A twin that fails (singular pose,
diverged solver) re-initialises from the rig the same way; it never stops the rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.signals import (DecodedSensors, SignalConfig, adc_to_curvature, curvature_to_adc,
                         lowpass_coefficients, lowpass_step, rad_to_sectors)
from model_builder.erls import ErlsPlant
from model_builder.errors import TwinError
from model_builder.spec import LinkageSpec
from twin.observer_gains import CHANNELS, GainSchedule, ObserverSettings, gain_schedule


@dataclass(frozen=True)
class TwinTick:
    """One frame seen by the lockstep twin.

    Attributes
    ----------
    t_s : float
        Rig time of the frame (s from the twin's start).
    predicted : tuple of float
        The twin's prediction of the frame: drive-filtered alpha (rad), C1, C3 (1/m).
    predicted_sectors : float
        The predicted alpha in encoder sectors (not rounded).
    innovation : tuple of float
        measured - predicted, what the filter corrects with: alpha (encoder sectors), C1, C3
        (1/m), the prediction not quantised.
    residual : tuple of float
        measured - predicted like for like: the prediction through the rig's encoder and ADCs
        (whole sectors, ADC codes decoded to 1/m), what the monitor watches.
    innovation_std : tuple of float
        The model's standard deviation of each innovation (same units).
    torque_disturbance_nm : float
        The estimated torque the rig's motor shaft gets beyond what its DAC code says (N m).
    applied_torque_nm : float
        The torque the rig reported applying over the interval that ended at ``t_s``.
    twin_alpha_rad, twin_c1_per_m, twin_c2_per_m, twin_c3_per_m : float
        The twin's own signals before the correction (no drive filter, no quantisation).
    link_frequencies_hz : tuple of float
        The twin's crank-, coupler-, follower-dominated modes at this pose.
    tracking : bool
        False while the rig's drive is disabled (brake on) or just after a re-initialisation.
    """

    t_s: float
    predicted: tuple[float, float, float]
    predicted_sectors: float
    innovation: tuple[float, float, float]
    residual: tuple[float, float, float]
    innovation_std: tuple[float, float, float]
    torque_disturbance_nm: float
    applied_torque_nm: float
    twin_alpha_rad: float
    twin_c1_per_m: float
    twin_c2_per_m: float
    twin_c3_per_m: float
    link_frequencies_hz: tuple[float, float, float]
    tracking: bool


class LockstepTwin:
    """The ERLS twin run as an observer of the rig, one frame at a time.

    Parameters
    ----------
    spec : LinkageSpec
    signals : SignalConfig
        The rig's signal chain (drive filter, encoder, ADC resolutions).
    sampling_time_s : float
        T, the frame period (s).
    settings : ObserverSettings
    schedule : GainSchedule, optional
        Precomputed gains (default: :func:`gain_schedule`, cached on disk).

    Attributes
    ----------
    n_reinit : int
        How often the twin re-initialised from the rig (drive disabled, or the twin failed).
    messages : list of str
        Why it re-initialised after a failure.
    """

    def __init__(self, spec: LinkageSpec, signals: SignalConfig, sampling_time_s: float,
                 settings: ObserverSettings = ObserverSettings(),
                 schedule: GainSchedule | None = None) -> None:
        self.spec = spec
        self.signals = signals
        self.T = float(sampling_time_s)
        self.settings = settings
        self.schedule = schedule if schedule is not None else gain_schedule(
            spec, signals, sampling_time_s, settings)
        self.plant = ErlsPlant(spec, settings.mesh, max_step_s=settings.max_step_s,
                               link_points=False)
        self.lowpass = lowpass_coefficients(signals.lowpass_rad_per_s, sampling_time_s,
                                            signals.lowpass_discretisation)
        self.n = self.plant.model.n_dof
        self.n_reinit = 0
        self.messages: list[str] = []
        self._offset = np.zeros(3)          # known sensor offsets: alpha (rad), C1, C3 (1/m)
        self._torque_gain = 1.0              # known drive gain: delivered / commanded
        self._t = 0.0
        self._d = 0.0
        self._alpha_f = 0.0
        self._alpha_prev = 0.0

    @property
    def torque_disturbance_nm(self) -> float:
        return self._d

    def warm_up(self, measured: DecodedSensors, applied_torque_nm: float) -> None:
        """Run one predict-correct cycle on a made-up frame and forget it: the first frame of a
        real run then costs what every frame costs (no compiled code loaded in the loop)."""
        self.reset(measured, applied_torque_nm)
        self.step(measured, applied_torque_nm, True)
        self.n_reinit = 0
        self._t = 0.0

    def accommodate(self, event) -> str:
        """Take a diagnosed sensor offset or drive gain into the twin; returns what changed.

        A sensor offset (``event.cause == "sensor"`` with an ``offset`` estimate, in the
        channel's unit: sectors or 1/m) is subtracted from that channel from now on; a drive gain
        (``"actuator"`` with ``torque_gain``) multiplies the torque the rig reports.  Other
        causes change nothing here (the monitor re-arms at the new level instead).
        """
        if event.cause == "sensor" and "offset" in event.estimate:
            self._add_offset(event.channel, event.estimate["offset"])
            return f"{event.channel} offset {event.estimate['offset']:+.4g} taken out"
        if event.cause == "actuator" and "torque_gain" in event.estimate:
            gain = event.estimate["torque_gain"]
            self._torque_gain *= gain
            self._d -= event.magnitude
            return f"drive gain x{gain:.3f} taken in"
        return ""

    @property
    def sensor_offsets(self) -> dict[str, float]:
        """The sensor offsets taken out so far: alpha in encoder sectors, C1 and C3 in 1/m."""
        to_sectors = rad_to_sectors(1.0, self.signals)
        return {"alpha": float(self._offset[0] * to_sectors), "c1_per_m": float(self._offset[1]),
                "c3_per_m": float(self._offset[2])}

    def correct_offset(self, correction) -> str:
        """Add a monitor's :class:`~twin.divergence.OffsetCorrection` to the offset of its
        channel taken out so far; returns what changed."""
        total = self._add_offset(correction.channel, correction.delta)
        return f"{correction.channel} offset corrected by {correction.delta:+.4g} to {total:+.4g}"

    def _add_offset(self, channel: str, offset: float) -> float:
        """Subtract ``offset`` (sectors for alpha, 1/m) more from ``channel``; the total."""
        j = CHANNELS.index(channel)
        scale = 1.0 / rad_to_sectors(1.0, self.signals) if j == 0 else 1.0
        self._offset[j] += offset * scale
        return self._offset[j] / scale

    def reset(self, measured: DecodedSensors, applied_torque_nm: float, t_s: float = 0.0
              ) -> TwinTick:
        """Start at rest at the rig's measured crank angle (static equilibrium of the twin).

        The torque disturbance starts as the difference between the torque the rig applies and
        the twin's holding torque (zero when the drive is disabled and the brake holds).
        """
        m = self.plant.reset(measured.alpha_rad)
        self._d = applied_torque_nm - self.plant.holding_torque_nm if applied_torque_nm else 0.0
        self._alpha_f = self._alpha_prev = m.alpha_rad
        self._t = t_s
        return self._tick(measured, (m.alpha_rad, m.c1_per_m, m.c3_per_m),
                          (m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m), applied_torque_nm,
                          np.zeros(3), self.schedule.at(measured.alpha_rad), tracking=False)

    def step(self, measured: DecodedSensors, applied_torque_nm: float, drive_enabled: bool,
             t_s: float | None = None) -> TwinTick:
        """Predict the frame, then correct with it.

        ``applied_torque_nm`` is what the rig's frame says its drive applied over the tick that
        ended at it; ``t_s`` the frame's rig time (default: one tick after the last frame).
        Frames lost on the way (a gap of several ticks) are bridged by predicting over the gap
        under that torque, then correcting once.
        """
        n_ticks = 1 if t_s is None else max(1, round((t_s - self._t) / self.T))
        self._t += n_ticks * self.T
        measured = self._compensated(measured)
        if not drive_enabled:
            self.n_reinit += 1
            return self.reset(measured, 0.0, self._t)
        torque = applied_torque_nm * self._torque_gain + self._d
        try:
            for _ in range(n_ticks - 1):
                alpha = float(self.plant.advance_signals(torque, self.T)[0])
                self._alpha_f = lowpass_step(self.lowpass, self._alpha_f, self._alpha_prev, alpha)
                self._alpha_prev = alpha
            signals = self.plant.advance_signals(torque, self.T)   # alpha, C1, C2, C3
        except TwinError as exc:
            self.n_reinit += 1
            self.messages.append(f"t = {self._t:.3f} s: {exc}")
            tick = self.reset(measured, applied_torque_nm, self._t)
            return tick
        alpha, c1, c2, c3 = (float(v) for v in signals)
        alpha_f = lowpass_step(self.lowpass, self._alpha_f, self._alpha_prev, alpha)
        predicted = (alpha_f, c1, c3)
        nu = np.array([measured.alpha_rad, measured.c1_per_m, measured.c3_per_m]) - predicted
        scheduled = self.schedule.at(measured.alpha_rad)
        dz = scheduled[0] @ nu
        n = self.n
        self.plant.add_to_state(dz[:n], dz[n:2 * n])
        self._d += dz[2 * n]
        self._alpha_f = alpha_f + dz[2 * n + 1]
        self._alpha_prev = self.plant.alpha_rad
        return self._tick(measured, predicted, (alpha, c1, c2, c3), applied_torque_nm, nu,
                          scheduled, tracking=True)

    def _compensated(self, measured: DecodedSensors) -> DecodedSensors:
        """The frame with the known sensor offsets taken out."""
        if not self._offset.any():
            return measured
        to_sectors = rad_to_sectors(1.0, self.signals)
        return DecodedSensors(measured.sectors - round(self._offset[0] * to_sectors),
                              measured.alpha_rad - self._offset[0],
                              measured.c1_per_m - self._offset[1],
                              measured.c3_per_m - self._offset[2])

    def _tick(self, measured: DecodedSensors, predicted, twin_signals, applied: float,
              nu: np.ndarray, scheduled, tracking: bool) -> TwinTick:
        """The frame's :class:`TwinTick`; ``twin_signals`` are the twin's alpha (rad), C1, C2,
        C3 (1/m) before the correction."""
        _, cov, freqs = scheduled
        cfg = self.signals
        to_sectors = rad_to_sectors(1.0, cfg)
        std = np.sqrt(np.diag(cov))
        predicted_sectors = predicted[0] * to_sectors
        residual = (float(measured.sectors - round(predicted_sectors)),
                    measured.c1_per_m - adc_to_curvature(curvature_to_adc(predicted[1], 1, cfg), 1, cfg),
                    measured.c3_per_m - adc_to_curvature(curvature_to_adc(predicted[2], 3, cfg), 3, cfg))
        return TwinTick(self._t, tuple(float(p) for p in predicted), float(predicted_sectors),
                        (float(nu[0] * to_sectors), float(nu[1]), float(nu[2])), residual,
                        (float(std[0] * to_sectors), float(std[1]), float(std[2])),
                        float(self._d), float(applied), *(float(v) for v in twin_signals),
                        tuple(float(f) for f in freqs),
                        tracking)
