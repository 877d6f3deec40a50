"""The lockstep twin: an observer that predicts every rig frame and is corrected by it.

A twin fed only the rig's torque cannot stay with the rig: the rest pose is a saddle (rigid rate
~1.5 1/s), so any model error grows like exp(1.5 t).  The twin is therefore a Kalman filter
around the full nonlinear ERLS model:

* **predict**: the ERLS plant advances one tick of T under the torque the rig reports it applied
  (its DAC code, through the same conversion the drive uses) plus the estimated torque
  disturbance ``d`` (N m); the drive's low-pass runs on the twin's crank angle exactly as the
  rig's (:func:`hil.signals.lowpass_k`), so the prediction is compared like for like;
* **correct**: the innovation ``nu = measured - predicted`` (crank angle in rad after the drive
  filter, C1 and C3 in 1/m) moves the ERLS state, ``d`` and the filter state by a Kalman gain.

The gain is the steady-state gain of the ERLS model *linearised about the current pose*
(:mod:`twin.lockstep.gains`), interpolated in the measured crank angle.  Why this
filter: the full nonlinear model predicts (large motions, Coriolis and centripetal terms), a
Jacobian per tick would cost ~50 extra ERLS ticks, and the linearised gain changes slowly with
the pose; the torque-disturbance state makes a torque error (friction beyond the spec's
``[motor]`` table, which the ERLS plant applies itself, a drive gain fault, a heavier tip) a
signal of its own instead of a bias on every channel.

A frame's predict and correct is one compiled call, :func:`observe_k` (the plant's compiled tick
of :func:`model_builder.erls.plant.driven`, the gain interpolated and applied in place by
:func:`correct_k`): the Python around it builds the :class:`TwinTick`.  With
``[monitor.observer] model = "erls-modal"`` (``twin run --model erls-modal``) the twin is the
modal ERLS twin (:mod:`model_builder.erls_modal`), predicted by :func:`observe_modal_k` and
corrected the same way on its state ``[eta, q]``, with gains of its own linearisation.

When the rig's drive is disabled its brake holds the crank: the twin then re-initialises at the
rig's measured angle each frame (nothing to predict).  A twin that fails (singular pose,
diverged solver) re-initialises from the rig the same way; it never stops the rig.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hil.signals import (DecodedSensors, SignalConfig, adc_to_curvature_k, curvature_to_adc_k,
                         lowpass_coefficients, lowpass_k, rad_to_sectors)
from model_builder.erls import ErlsPlant
from model_builder.erls.plant import FR_HUB, driven
from model_builder.erls.stepper import A_ALPHA, A_DONE, A_ITER, A_OK
from model_builder.erls_modal import ModalErlsPlant
from model_builder.erls_modal.kernels import (M_ALPHA, M_DONE, M_OK, W_XI, W_Y, modal_tick,
                                              sensor_values)
from model_builder.jit import njit
from model_builder.spec import LinkageSpec
from twin.lockstep.gains import CHANNELS, GainSchedule, gain_schedule, schedule_pose
from twin.loop.configuration import ObserverSettings

# Slots of the observer's state array: torque disturbance d (N m), drive-filtered alpha of the
# twin and its unfiltered alpha at the last frame (rad).
OB_D, OB_ALPHA_F, OB_ALPHA_PREV = range(3)
# Slots of the output of observe_k: success, plant steps, Newton iterations, steps of a failed
# tick; the prediction (filtered alpha rad, C1, C3 1/m) and its alpha in sectors; the twin's
# alpha, C1, C2, C3 before the correction; the innovation (rad, 1/m); the innovation standard
# deviations (rad, 1/m); the residual like for like (sectors, 1/m); the link frequencies (Hz).
(K_OK, K_STEPS, K_ITER, K_FAILED_DONE, K_PRED, K_PRED_SECTORS, K_TWIN, K_NU, K_STD, K_RES,
 K_FREQ) = 0, 1, 2, 3, 4, 7, 8, 12, 15, 18, 21
N_KERNEL_OUT = 24


class TwinTick(NamedTuple):
    """One frame seen by the lockstep twin.

    An immutable record built once per frame: a named tuple (see
    :class:`~controller.scheme.TorqueTerms`); ``TwinTick._fields`` names the fields in order.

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
    gate : ndarray, shape (2, 3)
        Innovation gating: a channel whose innovation (alpha in rad, C1, C3 in 1/m) is off
        ``gate[0]`` by more than ``gate[1]`` corrects nothing on that frame (the monitor sets
        them to its spike limits: a frame it will call a sensor's jump must not move the twin;
        infinite: no gate).
    """

    def __init__(self, spec: LinkageSpec, signals: SignalConfig, sampling_time_s: float,
                 settings: ObserverSettings,
                 schedule: GainSchedule | None = None) -> None:
        self.spec = spec
        self.signals = signals
        self.T = float(sampling_time_s)
        self.settings = settings
        self.schedule = schedule if schedule is not None else gain_schedule(
            spec, signals, sampling_time_s, settings)
        self.plant: ErlsPlant | ModalErlsPlant
        if settings.model == "erls-modal":
            self.plant = ModalErlsPlant(spec, settings.mesh, n_modes=spec.erls_modal_modes,
                                        link_points=False)
        else:
            self.plant = ErlsPlant(spec, settings.mesh, max_step_s=settings.max_step_s,
                                   link_points=False)
        self.n_reinit = 0
        self.messages: list[str] = []
        self._offset = np.zeros(3)          # known sensor offsets: alpha (rad), C1, C3 (1/m)
        self._offset_taken = False           # whether any was taken out
        self._torque_gain = 1.0              # known drive gain: delivered / commanded
        self._t = 0.0
        self._obs = np.zeros(3)              # OB_* slots
        self._to_sectors = rad_to_sectors(1.0, signals)
        self._quant = np.array([self._to_sectors, signals.c1_full_scale_per_m,
                                signals.c3_full_scale_per_m, signals.adc_full_scale_v,
                                signals.adc_bits], dtype=float)
        lp = lowpass_coefficients(signals.lowpass_rad_per_s, sampling_time_s,
                                  signals.lowpass_discretisation)
        self._lowpass = np.array([lp.a, lp.b0, lp.b1])
        self._measured = np.zeros(4)
        self._out = np.zeros(N_KERNEL_OUT)
        self.gate = np.full((2, 3), np.inf)
        sch = self.schedule
        self._schedule = (sch.alpha_rad, sch.gain, sch.innovation_cov, sch.frequencies_hz)
        # The compiled call's arrays, all owned for the twin's life and changed in place: put
        # together once, not on every frame (a third of the frame's Python otherwise).
        plant = self.plant
        head = (*plant.kernel_arrays(), plant.settings(self.T) if isinstance(
            plant, ModalErlsPlant) else plant.friction_parameters(self.T))
        self._kernel_args = (head, (self._lowpass, self._obs, self._measured, *self._schedule,
                                    self._quant, self.gate, self._out))

    @property
    def torque_disturbance_nm(self) -> float:
        return float(self._obs[OB_D])

    def warm_up(self, measured: DecodedSensors, applied_torque_nm: float) -> None:
        """Run one predict-correct cycle on a made-up frame and forget it: the first frame of a
        real run then costs what every frame costs (no compiled code loaded in the loop)."""
        self.reset(measured, applied_torque_nm)
        self.step(measured, applied_torque_nm, True)
        self.n_reinit = 0
        self._t = 0.0

    def gauge_response(self, alpha_rad: float, n_frames: int = 200) -> np.ndarray:
        """How much of a constant error of each gauge (C1, C3) stays in its innovation once the
        filter has settled, at rest at ``alpha_rad``: shape (2,).

        The filter corrects the twin's state with every innovation, so a gauge that reads a
        little off for good is partly absorbed into the state (C1, which the crank's elastic
        state answers to, keeps about 0.27 of it; C3 about 1.16); the rest is what the monitor
        sees, and what it must divide by to tell the error's size.  Measured by running this
        twin on frames of its own static prediction with one gauge offset (``n_frames``: 0.3 s
        settles it to 0.2 %); the twin is left reset, to be started by its caller.
        """
        out = np.zeros(2)
        offset = 1e-3
        for g in range(2):
            m = self.plant.reset(alpha_rad)
            hold = self.plant.holding_torque_nm
            sectors = rad_to_sectors(m.alpha_rad, self.signals)
            curvatures = [m.c1_per_m, m.c3_per_m]
            frame = DecodedSensors(round(sectors), m.alpha_rad, *curvatures)
            self.reset(frame, hold)
            curvatures[g] += offset
            shifted = DecodedSensors(round(sectors), m.alpha_rad, *curvatures)
            for _ in range(n_frames):
                tick = self.step(shifted, hold, True)
            out[g] = tick.innovation[1 + g] / offset
        self.n_reinit = 0
        self._t = 0.0
        return out

    def accommodate(self, event) -> str:
        """Take a diagnosed sensor offset or drive gain into the twin; returns what changed.

        A sensor's one-frame jump (``event.kind == "spike"``, cause ``"sensor"``, with an
        ``offset`` estimate in the channel's unit: sectors or 1/m) is subtracted from that
        channel from now on; a drive gain (``"actuator"`` with ``torque_gain``) multiplies the
        torque the rig reports.  Other events change nothing here: the monitor re-baselines
        instead (a sensor offset found as a shift has been partly absorbed into the twin's
        state by then, and is not its size).
        """
        if event.kind == "spike" and event.cause == "sensor" and "offset" in event.estimate:
            self._add_offset(event.channel, event.estimate["offset"])
            return f"{event.channel} offset {event.estimate['offset']:+.4g} taken out"
        if event.cause == "actuator" and "torque_gain" in event.estimate:
            gain = event.estimate["torque_gain"]
            self._torque_gain *= gain
            self._obs[OB_D] -= event.magnitude
            return f"drive gain x{gain:.3f} taken in"
        return ""

    def set_gate(self, center: np.ndarray, limit: np.ndarray) -> None:
        """Gate the next corrections (:attr:`gate`): ``center`` and ``limit`` per channel in the
        monitor's units (alpha in encoder sectors, C1 and C3 in 1/m)."""
        scale = np.array([1.0 / self._to_sectors, 1.0, 1.0])
        self.gate[0] = center * scale
        self.gate[1] = limit * scale

    @property
    def sensor_offsets(self) -> dict[str, float]:
        """The sensor offsets taken out so far: alpha in encoder sectors, C1 and C3 in 1/m."""
        to_sectors = rad_to_sectors(1.0, self.signals)
        return {"alpha": float(self._offset[0] * to_sectors), "c1_per_m": float(self._offset[1]),
                "c3_per_m": float(self._offset[2])}

    def correct_offset(self, correction) -> str:
        """Add a monitor's :class:`~twin.lockstep.divergence.OffsetCorrection` to the offset of its
        channel taken out so far; returns what changed."""
        total = self._add_offset(correction.channel, correction.delta)
        return f"{correction.channel} offset corrected by {correction.delta:+.4g} to {total:+.4g}"

    def _add_offset(self, channel: str, offset: float) -> float:
        """Subtract ``offset`` (sectors for alpha, 1/m) more from ``channel``; the total."""
        j = CHANNELS.index(channel)
        scale = 1.0 / rad_to_sectors(1.0, self.signals) if j == 0 else 1.0
        self._offset[j] += offset * scale
        self._offset_taken = True
        return self._offset[j] / scale

    def reset(self, measured: DecodedSensors, applied_torque_nm: float, t_s: float = 0.0
              ) -> TwinTick:
        """Start at rest at the rig's measured crank angle (static equilibrium of the twin).

        The torque disturbance starts as the difference between the torque the rig applies and
        the twin's holding torque (zero when the drive is disabled and the brake holds).
        """
        m = self.plant.reset(measured.alpha_rad)
        obs = self._obs
        obs[OB_D] = applied_torque_nm - self.plant.holding_torque_nm if applied_torque_nm else 0.0
        obs[OB_ALPHA_F] = obs[OB_ALPHA_PREV] = m.alpha_rad
        self._t = t_s
        out = self._out
        out[K_NU:K_NU + 3] = 0.0
        out[K_TWIN:K_TWIN + 4] = (m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m)
        describe_k(self._frame(measured), m.alpha_rad, m.c1_per_m, m.c3_per_m,
                   self._schedule[0], *self._schedule[2:], self._quant, out)
        return self._tick(applied_torque_nm, tracking=False)

    def step(self, measured: DecodedSensors, applied_torque_nm: float, drive_enabled: bool,
             t_s: float | None = None) -> TwinTick:
        """Predict the frame, then correct with it (:func:`observe_k`).

        ``applied_torque_nm`` is what the rig's frame says its drive applied over the tick that
        ended at it; ``t_s`` the frame's rig time (default: one tick after the last frame).
        Frames lost on the way (a gap of several ticks) are bridged by predicting over the gap
        under that torque, then correcting once.
        """
        n_ticks = 1 if t_s is None else max(1, round((t_s - self._t) / self.T))
        # the frame's own time when it has one: exact, not a sum of ticks
        self._t = t_s if t_s is not None and t_s > self._t else self._t + n_ticks * self.T
        measured = self._compensated(measured)
        if not drive_enabled:
            self.n_reinit += 1
            return self.reset(measured, 0.0, self._t)
        torque = applied_torque_nm * self._torque_gain + float(self._obs[OB_D])
        plant = self.plant
        if plant.status != "running":
            return self._reinitialise(measured, applied_torque_nm,
                                      f"erls plant {plant.status}: {plant.message or 'not reset'}")
        if not math.isfinite(torque):
            return self._reinitialise(measured, applied_torque_nm,
                                      f"torque {torque!r} N m is not finite")
        out = self._out
        self._frame(measured)
        head, tail = self._kernel_args
        if isinstance(plant, ModalErlsPlant):
            done = observe_modal_k(*head, torque, self.T, n_ticks, *tail)
            plant.account(done, self.T, int(out[K_STEPS]), torque)
        else:
            done = observe_k(*head, torque, self.T, n_ticks, *tail)
            plant.account(done, self.T, int(out[K_STEPS]), int(out[K_ITER]))
        if out[K_OK] != 1.0:
            return self._reinitialise(measured, applied_torque_nm,
                                      plant.fail(int(out[K_FAILED_DONE]), self.T))
        return self._tick(applied_torque_nm, tracking=True)

    def _reinitialise(self, measured: DecodedSensors, applied_torque_nm: float, why: str
                      ) -> TwinTick:
        """Start again from the rig's frame after the twin failed (``why``)."""
        self.n_reinit += 1
        self.messages.append(f"t = {self._t:.3f} s: {why}")
        return self.reset(measured, applied_torque_nm, self._t)

    def _frame(self, measured: DecodedSensors) -> np.ndarray:
        """The frame as :func:`observe_k` reads it: alpha (rad), C1, C3 (1/m), sectors."""
        f = self._measured
        f[0], f[1], f[2], f[3] = (measured.alpha_rad, measured.c1_per_m, measured.c3_per_m,
                                  measured.sectors)
        return f

    def _compensated(self, measured: DecodedSensors) -> DecodedSensors:
        """The frame with the known sensor offsets taken out."""
        if not self._offset_taken:
            return measured
        to_sectors = rad_to_sectors(1.0, self.signals)
        return DecodedSensors(measured.sectors - round(self._offset[0] * to_sectors),
                              measured.alpha_rad - self._offset[0],
                              measured.c1_per_m - self._offset[1],
                              measured.c3_per_m - self._offset[2])

    def _tick(self, applied: float, tracking: bool) -> TwinTick:
        """The frame's :class:`TwinTick` from the kernels' output (K_* slots)."""
        o = self._out.tolist()
        s = self._to_sectors
        return TwinTick(self._t, tuple(o[K_PRED:K_PRED + 3]), o[K_PRED_SECTORS],
                        (o[K_NU] * s, o[K_NU + 1], o[K_NU + 2]), tuple(o[K_RES:K_RES + 3]),
                        (o[K_STD] * s, o[K_STD + 1], o[K_STD + 2]), float(self._obs[OB_D]),
                        float(applied), *o[K_TWIN:K_TWIN + 4], tuple(o[K_FREQ:K_FREQ + 3]),
                        tracking)


@njit
def observe_k(pf, pi, st, work, jl, pout, max_step, friction, torque, T, n_ticks, lowpass,
              obs, measured, grid, gains, covs, freqs, quant, gate, out):
    """Predict ``n_ticks`` ticks of T under ``torque`` (N m), then correct once with the frame:
    :meth:`LockstepTwin.step` in one compiled call, into ``out`` (K_* slots); returns the
    ticks done.

    ``lowpass`` = (a, b0, b1) of the drive filter; ``obs`` the OB_* state, in place;
    ``measured`` = (alpha rad, C1, C3 1/m, alpha in whole sectors); ``grid``, ``gains``,
    ``covs``, ``freqs`` the :class:`~twin.lockstep.gains.GainSchedule` arrays; ``quant`` as in
    :func:`describe_k`; ``gate`` (2, 3): a channel whose innovation is off ``gate[0]`` by more
    than ``gate[1]`` is left out of the correction.  The ERLS state, d and the filtered alpha
    move by the gain at the measured pose times the innovation.  On a failed tick
    ``out[K_OK]`` is 0 and the state is where the plant stopped.
    """
    a, b0, b1 = lowpass[0], lowpass[1], lowpass[2]
    out[K_OK], out[K_STEPS], out[K_ITER] = 0.0, 0.0, 0.0
    for k in range(n_ticks):
        driven(pf, pi, st, work, jl, pout, torque, T, max_step, friction)
        out[K_ITER] += pout[A_ITER]
        if pout[A_OK] != 1.0:
            out[K_FAILED_DONE] = pout[A_DONE]
            return k
        out[K_STEPS] += pout[A_DONE]
        if k < n_ticks - 1:
            obs[OB_ALPHA_F] = lowpass_k(a, b0, b1, obs[OB_ALPHA_F], obs[OB_ALPHA_PREV],
                                        pout[A_ALPHA])
            obs[OB_ALPHA_PREV] = pout[A_ALPHA]
    alpha_f = lowpass_k(a, b0, b1, obs[OB_ALPHA_F], obs[OB_ALPHA_PREV], pout[A_ALPHA])
    correct_k(st, obs, alpha_f, pout[A_ALPHA + 1], pout[A_ALPHA + 3], measured, grid, gains,
              covs, freqs, quant, gate, out, pout[A_ALPHA:A_ALPHA + 4])
    # the twin's alpha after the correction: q + phi_A (the hub's slot of x, FR_HUB)
    obs[OB_ALPHA_PREV] = st[0, st.shape[1] - 1] + st[0, int(friction[FR_HUB])]
    out[K_OK] = 1.0
    return n_ticks


@njit
def observe_modal_k(rows, st, work, pout, settings, torque, T, n_ticks, lowpass, obs,
                    measured, grid, gains, covs, freqs, quant, gate, out):
    """:func:`observe_k` on the modal ERLS twin (its compiled tick,
    :func:`model_builder.erls_modal.kernels.modal_tick`; its state ``[eta, q]`` and rate)."""
    a, b0, b1 = lowpass[0], lowpass[1], lowpass[2]
    out[K_OK], out[K_STEPS], out[K_ITER] = 0.0, 0.0, 0.0
    for k in range(n_ticks):
        modal_tick(rows, settings, st, work, pout, torque, T)
        if pout[M_OK] != 1.0:
            out[K_FAILED_DONE] = pout[M_DONE]
            return k
        out[K_STEPS] += pout[M_DONE]
        if k < n_ticks - 1:
            obs[OB_ALPHA_F] = lowpass_k(a, b0, b1, obs[OB_ALPHA_F], obs[OB_ALPHA_PREV],
                                        pout[M_ALPHA])
            obs[OB_ALPHA_PREV] = pout[M_ALPHA]
    alpha_f = lowpass_k(a, b0, b1, obs[OB_ALPHA_F], obs[OB_ALPHA_PREV], pout[M_ALPHA])
    correct_k(st, obs, alpha_f, pout[M_ALPHA + 1], pout[M_ALPHA + 3], measured, grid, gains,
              covs, freqs, quant, gate, out, pout[M_ALPHA:M_ALPHA + 4])
    # the twin's alpha after the correction, the fast coordinates as the tick left them
    signals = work[W_Y]
    sensor_values(rows, settings, st[0], work[W_XI], signals)
    obs[OB_ALPHA_PREV] = signals[0]
    out[K_OK] = 1.0
    return n_ticks


@njit
def correct_k(st, obs, alpha_f, c1, c3, measured, grid, gains, covs, freqs, quant, gate, out,
              twin_signals):
    """The correction of a predict-correct cycle: the innovation of the prediction (filtered
    alpha, C1, C3) against ``measured``, the state rows ``st = [x, v, ...]``, d and the
    filtered alpha moved by the gain at the measured pose times the innovation (a channel whose
    innovation is off ``gate[0]`` by more than ``gate[1]`` left out), the twin's signals before
    the correction (alpha, C1, C2, C3) and the description of the prediction into ``out``."""
    predicted = (alpha_f, c1, c3)
    nu = (measured[0] - predicted[0], measured[1] - predicted[1], measured[2] - predicted[2])
    used = (0.0 if abs(nu[0] - gate[0, 0]) > gate[1, 0] else nu[0],
            0.0 if abs(nu[1] - gate[0, 1]) > gate[1, 1] else nu[1],
            0.0 if abs(nu[2] - gate[0, 2]) > gate[1, 2] else nu[2])
    j, wt = schedule_pose(grid, measured[0])
    n = st.shape[1]
    for i in range(2 * n + 2):
        dz = 0.0
        for c in range(3):
            dz += ((1.0 - wt) * gains[j, i, c] + wt * gains[j + 1, i, c]) * used[c]
        if i < n:
            st[0, i] += dz
        elif i < 2 * n:
            st[1, i - n] += dz
        elif i == 2 * n:
            obs[OB_D] += dz
        else:
            obs[OB_ALPHA_F] = alpha_f + dz
    for c in range(3):
        out[K_NU + c] = nu[c]
    for c in range(4):
        out[K_TWIN + c] = twin_signals[c]
    describe_k(measured, predicted[0], predicted[1], predicted[2], grid, covs, freqs, quant, out)


@njit
def describe_k(measured, alpha_f, c1, c3, grid, covs, freqs, quant, out):
    """The prediction (drive-filtered alpha rad, C1, C3 1/m) against the frame ``measured``
    into ``out``: K_PRED, K_PRED_SECTORS, the residual like for like K_RES (the prediction
    through the rig's encoder and ADCs), and the schedule's innovation standard deviations
    K_STD and link frequencies K_FREQ at the measured pose.

    ``quant`` = (sectors per rad, C1 and C3 full scale 1/m, ADC full scale V, ADC bits).
    """
    predicted = (alpha_f, c1, c3)
    j, wt = schedule_pose(grid, measured[0])
    for c in range(3):
        out[K_PRED + c] = predicted[c]
        out[K_STD + c] = math.sqrt((1.0 - wt) * covs[j, c, c] + wt * covs[j + 1, c, c])
        out[K_FREQ + c] = (1.0 - wt) * freqs[j, c] + wt * freqs[j + 1, c]
    out[K_PRED_SECTORS] = alpha_f * quant[0]
    out[K_RES] = measured[3] - round(out[K_PRED_SECTORS])
    bits = int(quant[4])
    for c in range(1, 3):
        code = curvature_to_adc_k(predicted[c], quant[c], quant[3], bits)
        out[K_RES + c] = measured[c] - adc_to_curvature_k(code, quant[c], quant[3], bits)

