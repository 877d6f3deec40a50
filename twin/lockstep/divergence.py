"""The divergence monitor: when the rig stops behaving like its twin, on which channel, and why
-- and when the twin's model was never the rig's.

It reads the lockstep twin's residuals frame by frame (:class:`~twin.lockstep.observer.TwinTick`):
the measured minus the predicted frame, like for like (the prediction through the rig's encoder
and ADCs): crank angle in whole encoder sectors, curvatures C1, C3 (1/m), and the estimated
torque disturbance (N m).  It never sees the wire, so it runs unchanged on a live rig and on a
log of frames.  A run has three phases:

1. **Noise** (the first ``learn_s``): each residual's noise level and how far model error widens
   it with the excitation (:mod:`twin.lockstep.noise`).
2. **Mismatch** (up to ``mismatch_s``): what the residuals are when nothing has changed, as a
   function of the pose and, for the torque disturbance, of the crank's rate (a drive friction
   the spec lacks or mis-states; :mod:`twin.lockstep.baseline`).  A divergence present from the
   start is the twin's *model*, not a fault: it is reported once, as ``kind:
   "model-mismatch"``, with the parameter it points to (a link's EJ, ``motor.coulomb_friction_nm``,
   ``motor.viscous_friction_nm_s_per_rad``) and its size and the advice to calibrate, and it
   becomes the expected value the detectors judge against.  One-frame spikes are flagged from
   ``learn_s`` on.
3. **Detection**: on each residual minus its expected value, a *spike* detector (one frame far
   out: a miscount, a glitch), *CUSUM* (Page 1954) on an average over ``average_ticks`` frames
   (oscillations of model error average out, persistent shifts do not), a *torque* detector
   (the disturbance off its expected value for ``torque_hold_s``), and a *frequency watch* on
   the follower's ringing after each excitation (:mod:`twin.lockstep.frequency`).  Once a
   detector fires, ``classify_s`` of evidence name the cause (:mod:`twin.lockstep.isolation`).

After any event the monitor stays sighted: the twin takes a spike's sensor offset or a drive
gain in (:meth:`~twin.lockstep.observer.LockstepTwin.accommodate`), and every other diagnosis
re-baselines the channels it moved (a stiffness change rescales that gauge's expected value by
its EJ factor, every other shift is added to the expected value it moved); the detectors re-arm
at once on every channel, so a second fault is flagged with its own cause.  The same change is
not reported again within ``hold_s`` of its report: the same diagnosis, or a load or stiffness
change seen again on residuals it moved (at the next pose; a load the controller's integral
action works off); a re-sighting is re-baselined but does not restart the hold.  A spike's
offset is confirmed over the next ``classify_s``: the median of that channel's residual then
(the gauge's noise on the spike's frame, or all of it for a glitch that went away) is an :class:`OffsetCorrection` the twin adds (:attr:`DivergenceMonitor.corrections`).
The twin's filter never corrects itself with a frame the monitor calls a spike
(:meth:`DivergenceMonitor.spike_gate`).

An event is ``{"t", "channel", "kind", "magnitude", "cause", ...}``; ``t`` is when the monitor
knew: the rig time of the frame it knew on (s, the frame's sequence number since the run's first
frame times T), the time base of every report of a run.
"""

from __future__ import annotations

import math
from array import array
from collections import deque
from dataclasses import dataclass

import numpy as np

from model_builder.friction import MotorFriction
from twin.lockstep.baseline import (QUIET_AFTER_S, RESIDUALS, Regressors, ResidualModel,
                                    mismatches)
from twin.lockstep.detectors import Cusum, SpikeDetector, TorqueDetector
from twin.lockstep.events import Event
from twin.lockstep.frequency import FrequencyTracker, FrequencyWatch
from twin.lockstep.isolation import ALONG, SHOWN, STIFFNESS_RANGE, cause_of
from twin.lockstep.noise import Excitation, NoiseLevels, learn_noise
from twin.lockstep.observer import CHANNELS, TwinTick
from twin.loop.configuration import MonitorSettings

# After the twin stops tracking (the drive disabled and braked, or the twin re-initialised), the
# rig restarts from a braked, ringing state and the twin from rest, and the re-enabling torque
# jump rings the links unlike the closed-loop steps the frequency ratios were learned on: for
# this long (s; the trackers' 0.3 s window, the step's ~0.2 s curvature decay) the detectors
# hold and no excitation counts, while the observer converges.
RETRACK_SETTLE_S = 0.5
# Gauges whose vibration frequency is tracked.  Measured on the emulator over 60 s runs: the
# follower's closed-loop ringing after each step repeats to 0.5 % (ratio 0.873-0.881 to the
# twin's mode), the crank's scatters by +-3.5 % (0.83-0.89: damped by Kc1 within a cycle or two
# and bent quasi-statically by the 45 deg motion in the same window), too much to tell a 10 %
# stiffness change (-5 % in frequency) from; the crank's stiffness shows in C1's static shift.
TRACKED_GAUGES = ("C3",)
# Floats per first-seconds frame the monitor keeps: 4 residuals, 6 regressors (the holding
# torque, C1, C3, the holding torque, the friction's two), excitation, quiet.
SAMPLE_WIDTH = 12


@dataclass(frozen=True)
class OffsetCorrection:
    """A change to a sensor offset already taken into the twin, after its confirmation window.

    ``delta`` is in the channel's unit (whole sectors for alpha, 1/m for the gauges); ``t`` is
    when the monitor knew (s from the run's start).
    """

    t: float
    channel: str
    delta: float


@dataclass
class Learned:
    """What the first seconds taught, for reports and views: noise levels (alpha sectors, C1,
    C3 1/m, torque N m), the averaged residual's spread, the expected value's constant part,
    and the follower's nominal frequency ratio and spread per direction."""

    sigma: np.ndarray
    averaged_sigma: np.ndarray
    baseline: np.ndarray
    frequency_ratio: dict[str, tuple[float, float]]


@dataclass(frozen=True)
class _Levels:
    """:class:`NoiseLevels` and the provisional baseline (alpha sectors, C1, C3 1/m, torque
    N m) as floats, for the per-frame arithmetic."""

    learned: bool
    sigma: list[float]
    gain: list[float]
    averaged_sigma: list[float]
    provisional: list[float]

    @classmethod
    def of(cls, noise: NoiseLevels, provisional: np.ndarray) -> _Levels:
        return cls(noise.learned, noise.sigma.tolist(), noise.gain.tolist(),
                   noise.averaged_sigma.tolist(), provisional.tolist())


class DivergenceMonitor:
    """Watch the lockstep twin's residuals and raise :class:`Event` s (see the module docstring).

    Parameters
    ----------
    settings : MonitorSettings
    tick_s : float
        T, the frame period (s).
    gauge_response : ndarray, shape (2,), optional
        The share of a constant error of C1 and C3 that stays in their residuals once the
        twin's filter has absorbed the rest
        (:meth:`~twin.lockstep.observer.LockstepTwin.gauge_response`); default 1 (none absorbed).
    friction : MotorFriction, optional
        The twin's spec's drive friction (its smoothing is the friction regressors', its
        values what a friction mismatch is reported against); default none, smoothing 0.2 rad/s.

    Attributes
    ----------
    events : list of Event
    corrections : list of OffsetCorrection
    noise : NoiseLevels
    model : ResidualModel
        The residuals' expected values (fitted at ``mismatch_s``, re-baselined after events).
    """

    def __init__(self, settings: MonitorSettings, tick_s: float,
                 gauge_response: np.ndarray | None = None,
                 friction: MotorFriction | None = None) -> None:
        self.settings = settings
        self.tick_s = tick_s
        self.gauge_response = (np.ones(2) if gauge_response is None
                               else np.asarray(gauge_response, dtype=float))
        self.noise = NoiseLevels()
        self.model = ResidualModel()
        self.events: list[Event] = []
        self.corrections: list[OffsetCorrection] = []
        self._excitation = Excitation(settings.excitation_memory_s, tick_s)
        self.friction = MotorFriction(0.0, 0.0, 0.2) if friction is None else friction
        self._regressors = Regressors(tick_s, self.friction.smoothing_rad_per_s)
        # The first seconds' frames, SAMPLE_WIDTH floats each: residuals, regressors,
        # excitation, quiet (a flat array of doubles, which the garbage collector does not
        # track: a list of a row per frame triggered collections in the paced loop).
        self._samples = array("d")
        self._avg = [deque(maxlen=n) for n in settings.average_ticks]
        self._cusum = [Cusum(settings.cusum_drift, settings.cusum_threshold) for _ in CHANNELS]
        self._spike = SpikeDetector(settings.spike_sigma)
        self._torque = TorqueDetector(settings.torque_threshold_nm, settings.torque_hold_s)
        self._trackers = {g: FrequencyTracker(tick_s) for g in TRACKED_GAUGES}
        self._watches = {g: FrequencyWatch(settings.frequency_tolerance) for g in TRACKED_GAUGES}
        self._alarm: dict | None = None
        self._spike_held = dict.fromkeys(CHANNELS, -math.inf)
        self._confirming: dict[str, tuple[float, list[float]]] = {}
        self._diagnoses: list[tuple[float, str, str, frozenset]] = []
        self._provisional = np.zeros(4)
        # The noise levels and the provisional baseline again as floats, for the per-frame
        # arithmetic (a numpy scalar operation costs ~10x a float's; set by _learn_noise).
        self._levels = _Levels.of(self.noise, self._provisional)
        self._last_t = math.nan
        self._last_learned_t = math.nan
        self._paused_s = 0.0
        self._last_jump_t = 0.0
        self._settle_until = -math.inf
        self._tracked = False

    @property
    def learned(self) -> Learned:
        """What the first seconds taught (see :class:`Learned`)."""
        ratios = {f"{g} {'up' if d > 0 else 'down'}": v for g, w in self._watches.items()
                  for d, v in w.nominal.items()}
        baseline = self.model.offset if self.model.fitted else self._provisional
        return Learned(self.noise.sigma.copy(), self.noise.averaged_sigma.copy(),
                       baseline.copy(), ratios)

    def spike_gate(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the next frame's residuals are expected (alpha sectors, C1, C3 1/m) and how
        far from there one is a spike (infinite: not armed): the twin must not correct itself
        with a frame the monitor will call a sensor's jump
        (:attr:`~twin.lockstep.observer.LockstepTwin.gate`)."""
        limit = np.full(3, np.inf)
        if not self._levels.learned or not self._tracked or self._last_t < self._settle_until:
            return np.zeros(3), limit
        x = self._regressors.x
        center = (self.model.expected(x) if self.model.fitted else self._provisional)[:3]
        level, sigma, gain = self._excitation.level, self._levels.sigma, self._levels.gain
        for j, name in enumerate(CHANNELS):
            if self._last_t >= self._spike_held[name]:
                limit[j] = self._spike.limit(sigma[j], gain[j] * level)
        return center, limit

    def update(self, tick: TwinTick, measured_c1: float, measured_c3: float) -> list[Event]:
        """One frame; returns the events raised on it."""
        t = tick.t_s
        # Ticks since the last frame seen: more than one when the host skipped frames.
        n_ticks = 1 if math.isnan(self._last_t) else max(1, round((t - self._last_t) /
                                                                   self.tick_s))
        self._last_t = t
        if self._excitation.update(tick.applied_torque_nm):
            self._last_jump_t = t
            if t >= self._settle_until:
                for tracker in self._trackers.values():
                    tracker.excite()
        residual = tick.residual
        raw = [residual[0], residual[1], residual[2], tick.torque_disturbance_nm]
        x = self._regressors.update(tick.applied_torque_nm, tick.twin_c1_per_m,
                                    tick.twin_c3_per_m, tick.twin_alpha_rad, n_ticks)
        if not tick.tracking:
            if self._tracked:                  # not the drive's first enabling at the start
                for tracker in self._trackers.values():
                    tracker.abandon()
                self._settle_until = t + RETRACK_SETTLE_S
            return []
        self._tracked = True
        if t < self._settle_until:
            return []
        quiet = t - self._last_jump_t >= QUIET_AFTER_S
        events: list[Event] = []
        if not self.model.fitted:
            learned_t = self._learning_time(t, n_ticks)
            self._samples.extend((*raw, *x.tolist(), self._excitation.level, float(quiet)))
            if learned_t >= self.settings.learn_s:
                if not self._levels.learned:
                    self._learn_noise()
                e = [r - b for r, b in zip(raw, self._levels.provisional)]
                self._confirm(t, e)
                events += self._spikes(t, e)
            events += self._frequency(tick, measured_c1, measured_c3, t, n_ticks)
            if learned_t >= self.settings.mismatch_s:
                events += self._fit_model(t)
            self.events += events
            return events
        e = [r - v for r, v in zip(raw, self.model.expected(x).tolist())]
        self._confirm(t, e)
        events += self._spikes(t, e)
        self._shifts(t, e)
        since = self._torque.update(t, e[3], self._levels.gain[3] * self._excitation.level)
        if since is not None:
            self._raise_alarm(t, "torque", "disturbance", since)
        events += self._frequency(tick, measured_c1, measured_c3, t, n_ticks)
        if self._alarm is not None:
            self._alarm["after"].extend((*e, tick.applied_torque_nm))
            if t >= self._alarm["raised"] + self.settings.classify_s:
                events += self._classify(t, x)
        self.events += events
        return events

    # --- the first seconds ------------------------------------------------------------------

    def _learning_time(self, t: float, n_ticks: int) -> float:
        """How much of the run the first seconds' learning has seen at the frame of rig time
        ``t`` (s): the rig time less every stretch in which the twin was not tracking the rig
        (the drive off after a silence or a trip, and the settling of the re-tracked twin).

        A silence or a trip during the learning thus pauses it instead of cutting it short:
        the fit still gets ``mismatch_s`` of tracked frames, both poses of the reference (a fit
        on the first pose and a sliver of the second read a rest-torque difference of the
        re-synchronised drive as the twin's model: ``-0.074 N m`` at 3.5 s on a busy machine,
        for a silence from 2.5 to 3.0 s).  Frames lost on the wire while the twin tracks are
        bridged by it and are not a pause.
        """
        if not math.isnan(self._last_learned_t):
            self._paused_s += max(0.0, t - n_ticks * self.tick_s - self._last_learned_t)
        self._last_learned_t = t
        return t - self._paused_s + 0.5 * self.tick_s     # to the frame, whatever the rounding

    def _learn_noise(self) -> None:
        data = np.frombuffer(self._samples).reshape(-1, SAMPLE_WIDTH).copy()
        self._provisional = np.median(data[:, :4], axis=0)
        self.noise = learn_noise(data[:, :4] - self._provisional, data[:, 10], self.settings)
        self._levels = _Levels.of(self.noise, self._provisional)

    def _fit_model(self, t: float) -> list[Event]:
        """Fit the residuals' expected values on the first seconds; the mismatch they show."""
        if not self._levels.learned:
            self._learn_noise()
        data = np.frombuffer(self._samples).reshape(-1, SAMPLE_WIDTH).copy()
        self.model.fit(data[:, :4], data[:, 4:10], data[:, 11] > 0.5)
        del self._samples[:]
        found = mismatches(self.model, self.settings.mismatch_tolerance,
                           self.settings.torque_threshold_nm, self.gauge_response,
                           (self.friction.coulomb_nm, self.friction.viscous_nm_s_per_rad))
        if not found:
            return []
        first = found[0]
        estimate = {m.key: m.change for m in found}
        return [Event(t, first.channel, "model-mismatch", first.change, "model", first.where,
                      estimate,
                      "from the start of the run, the twin's spec differs from the rig: "
                      + ", ".join(m.text for m in found) + " (rig against twin); taken as "
                      "the twin's model error, not a fault.  Run `twin calibrate` on this "
                      "run's log (or `twin commission`) for a spec that fits this rig")]

    # --- detectors --------------------------------------------------------------------------

    def _spikes(self, t: float, e: list[float]) -> list[Event]:
        level, sigma, gain = self._excitation.level, self._levels.sigma, self._levels.gain
        for j, name in enumerate(CHANNELS):
            if t < self._spike_held[name] or not self._spike.fires(e[j], sigma[j],
                                                                   gain[j] * level):
                continue
            z = e[j] / sigma[j]
            where = "encoder" if name == "alpha" else name
            offset = float(round(e[j])) if name == "alpha" else float(e[j])   # whole sectors
            event = Event(t, name, "spike", float(e[j]), "sensor", where, {"offset": offset},
                          f"{name} jumped by {e[j]:+.4g} ({z:+.0f} sigma) in one frame")
            self._spike_held[name] = t + self.settings.classify_s
            self._confirming[name] = (t + self.settings.classify_s, [])
            self._alarm = None
            return [event]
        return []

    def _confirm(self, t: float, e: list[float]) -> None:
        """Gather each spiked channel's residual after its offset was taken in; at the window's
        end the median of its second half is the correction of that offset (whole sectors for
        the encoder) -- if the residual has settled: the twin had corrected its state with the
        spike's frame before the offset was known, and returns over the first frames after it;
        a remainder that still moves between the window's halves is that return, not an error
        of the offset, and is left alone."""
        for name in list(self._confirming):
            until, values = self._confirming[name]
            values.append(float(e[CHANNELS.index(name)]))
            if t < until:
                continue
            del self._confirming[name]
            half = len(values) // 2
            if half == 0:          # a window that ended before it gathered two frames
                continue
            first, second = float(np.median(values[:half])), float(np.median(values[half:]))
            j = CHANNELS.index(name)
            level = self.noise.sigma[j] * self.noise.averaged_sigma[j]
            if abs(second - first) > SHOWN * level:
                continue
            delta = float(round(second)) if name == "alpha" else second
            if delta:
                self.corrections.append(OffsetCorrection(t, name, delta))
                # the twin takes it in before the next frame: its residual then moves by
                # -delta, the monitor's own doing, not a jump of the sensor
                self._spike_held[name] = t + 1.5 * self.tick_s

    def _shifts(self, t: float, e: list[float]) -> None:
        level, sigma, gain = self._excitation.level, self._levels.sigma, self._levels.gain
        for j, name in enumerate(CHANNELS):
            # NoiseLevels.widened, on floats
            self._avg[j].append(e[j] / math.sqrt(sigma[j] * sigma[j]
                                                 + (gain[j] * level) * (gain[j] * level)))
            if name in self._confirming or len(self._avg[j]) < self._avg[j].maxlen:
                continue
            mean = (math.fsum(self._avg[j]) / len(self._avg[j])
                    / self._levels.averaged_sigma[j])
            if self._cusum[j].update(mean):
                self._raise_alarm(t, name, "shift")
                self._cusum[j].reset()

    def _frequency(self, tick: TwinTick, c1: float, c3: float, t: float, n_ticks: int
                   ) -> list[Event]:
        """Feed the frequency trackers (the frame ``n_ticks`` ticks after the last one seen)
        and judge what they measured."""
        out = []
        twin_hz = {"C1": tick.link_frequencies_hz[0], "C3": tick.link_frequencies_hz[2]}
        for gauge, value in (("C1", c1), ("C3", c3)):
            if gauge not in self._trackers:
                continue
            ratio = self._trackers[gauge].update(value, twin_hz[gauge], n_ticks)
            if ratio is None:
                continue
            verdict = self._watches[gauge].judge(ratio, self._excitation.sign)
            if verdict is None or not self.model.fitted:
                continue
            change, tolerance = verdict
            link = "follower" if gauge == "C3" else "crank"
            if self._explained("stiffness", link, frozenset({gauge}), t):
                continue
            out.append(Event(t, gauge, "frequency", change, "stiffness", link,
                             {"ej_factor": (1.0 + change) ** 2},
                             f"{link} vibration {change:+.1%} from its nominal ratio to the "
                             f"twin's mode ({twin_hz[gauge]:.2f} Hz; median of the last like "
                             f"excitations, tolerance {tolerance:.1%})"))
        return out

    # --- isolation and re-baselining ---------------------------------------------------------

    def _raise_alarm(self, t: float, channel: str, kind: str, onset: float | None = None
                     ) -> None:
        """A detector fired at ``t`` (on a departure that began at ``onset``): gather
        ``classify_s`` of evidence from now."""
        if self._alarm is None:
            self._alarm = {"t": t if onset is None else onset, "raised": t, "channel": channel,
                           "kind": kind, "after": array("d")}

    def _repeated(self, cause: str, where: str, t: float) -> bool:
        """Whether the same diagnosis was reported within ``hold_s``."""
        return any((e.cause, e.where) == (cause, where) and t - e.t < self.settings.hold_s
                   for e in self.events)

    def _explained(self, cause: str, where: str, strong: frozenset, t: float) -> bool:
        """Whether a diagnosis (its ``strong`` residuals: those shifted beyond
        :data:`~twin.lockstep.isolation.SHOWN`) is a change already reported, seen again: the
        same cause and place within ``hold_s``, or a load or stiffness change re-baselined at
        one pose and seen again within ``hold_s`` on no residual it did not move (at another
        pose, where its re-baselining is not exact; a load, which moves every residual, as the
        controller's integral action works it off over a second or two).  Actuator diagnoses,
        taken into the twin, are never explained away."""
        if cause == "actuator":
            return False
        if cause != "sensor" and self._repeated(cause, where, t):
            return True
        return any(c in ("load", "stiffness") and t - t0 < self.settings.hold_s
                   and strong <= m for t0, c, _, m in self._diagnoses)

    def _shift_noise(self) -> np.ndarray:
        """The noise of a shift, the median over the evidence window: half the spread of the
        averaged residual the CUSUM reads (the median of the window's 75 frames is three times
        as precise as an average of 8 for white noise; quantisation and model error that
        wander over many frames keep it to two); for the torque disturbance, a state that
        wanders slowly (+-0.04 N m at rest on the emulator, against 0.013 N m frame to frame),
        a third of the torque threshold at least."""
        noise = self.noise.sigma * np.append(0.5 * self.noise.averaged_sigma, 1.0)
        noise[3] = max(noise[3], self.settings.torque_threshold_nm / 3.0)
        return noise

    def _classify(self, t: float, x: np.ndarray) -> list[Event]:
        alarm, self._alarm = self._alarm, None
        after = np.frombuffer(alarm["after"]).reshape(-1, 5)
        shift = np.median(after[:, :4], axis=0)         # against the expected values
        z = shift / self._shift_noise()
        for c in self._cusum:
            c.reset()
        self._torque.reset()
        if np.max(np.abs(z)) < SHOWN:
            return []                                   # the alarm is not confirmed
        channel, cause, where, estimate = cause_of(
            shift, z, x, float(np.median(after[:, 4])), self.settings.torque_threshold_nm,
            self.gauge_response)
        j = RESIDUALS.index(channel)
        self._rebaseline(cause, channel, shift, z, estimate)
        # a tip mass loads every residual, by what the pose and the controller's integral
        # action make of it over the next seconds
        moved = (frozenset(RESIDUALS) if cause == "load" else
                 frozenset(RESIDUALS[i] for i in np.flatnonzero(np.abs(z) >= ALONG)))
        strong = frozenset(RESIDUALS[i] for i in np.flatnonzero(np.abs(z) >= SHOWN))
        if self._explained(cause, where, strong, t):
            # the same change, still standing; not a diagnosis of its own, so it does not
            # restart the hold (a chain of re-sightings held a second tip mass blind)
            return []
        self._diagnoses.append((t, cause, where, moved))
        return [Event(t, channel, alarm["kind"] if channel == alarm["channel"] else "shift",
                      float(shift[j]), cause, where, estimate,
                      f"shifts since the alarm at {alarm['t']:.3f} s: " + ", ".join(
                          f"{n} {d:+.3g} ({v:+.1f} sigma)" for n, d, v in
                          zip(RESIDUALS, shift, z)))]

    def _rebaseline(self, cause: str, channel: str, shift: np.ndarray, z: np.ndarray,
                    estimate: dict) -> None:
        """Make what an event explained the new normal (see the module): the twin takes a
        drive gain in itself; a stiffness change within the plausible range rescales its
        gauge's expected value at every pose (and the frequency watch's nominal); every other
        residual it moved, and every residual a load, a sensor offset seen as a shift (which
        the observer has partly absorbed by then) or an unexplained change moved, is shifted
        by its shift (a load seen again at another pose is its own repeat, not a new fault)."""
        if cause == "actuator":
            return
        factor = estimate.get("ej_factor", math.nan)
        j = RESIDUALS.index(channel)
        if cause == "stiffness" and STIFFNESS_RANGE[0] <= factor <= STIFFNESS_RANGE[1]:
            self.model.rescale(j, factor, self.gauge_response[j - 1])
            watch = self._watches.get(channel)
            if watch is not None:
                watch.rebase(math.sqrt(factor))
        for i in np.flatnonzero(np.abs(z) >= ALONG):
            if not (cause == "stiffness" and i == j):
                self.model.shift(int(i), float(shift[i]))
