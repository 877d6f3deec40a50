"""The divergence monitor: when the rig stops behaving like its twin, on which channel, and why.

It reads the lockstep twin's residuals frame by frame (:class:`~twin.lockstep.observer.TwinTick`): the
measured minus the predicted frame, like for like (the prediction through the rig's encoder and
ADCs): crank angle in whole encoder sectors, curvatures C1, C3 (1/m), and the estimated torque
disturbance (N m).  It never sees the wire, so it runs unchanged on a live rig
and on a log of frames.

* **Noise levels** are learned on the first ``learn_s`` seconds of a run (robust: median absolute
  deviation) unless configured, floored at the quantisation of each channel.  Model error grows
  with excitation -- a torque jump of the derivative kick rings the rig's 200 Hz second crank
  mode, 0.5 % off the twin's -- so each channel's level is widened by ``g * e`` with ``e`` a
  decaying memory of torque increments (N m) and ``g`` learned on the same first seconds.
* **Detectors** on each normalised residual z: a *spike* threshold (one frame beyond
  ``spike_sigma``: a miscount, a glitch), *CUSUM* (Page 1954) on z averaged over
  ``average_ticks`` frames (oscillations of model error average out, persistent shifts do not)
  with hysteresis on re-arming, and a *torque* threshold on the disturbance's departure from its
  learned baseline held for ``torque_hold_s``.  A *frequency tracker* measures the vibration
  frequency in C1 and C3 after each excitation and compares it with the twin's mode at that
  pose, relative to the ratio seen after the run's first three excitations (vibration control
  shifts the closed-loop frequencies from the open-loop modes: measured here 0.87 for the
  follower), judged by the median of the last three (:data:`TRACKED_GAUGES`: the follower).
* **Isolation** once a detector fires, over ``classify_s`` of evidence: the mean shift of every
  residual since the alarm against the second before it.
  One channel alone: that sensor -- unless a gauge's shift is what a softer or stiffer link
  would do to its static curvature (the ratio to the twin's static curvature of that link), then
  the link's stiffness.  A torque disturbance with the other channels consistent: the actuator.
  A torque disturbance together with a crank-angle or C1 shift: a load (mass) change.  A
  frequency shift: the stiffness of that link.
* **Confirmation** of a sensor spike: its offset is the one frame's residual, taken into the twin
  at once; over the ``classify_s`` after it, the median of that channel's residual (what the
  one-frame estimate missed: the gauge's noise on that frame, or all of it for a glitch that
  went away) is an :class:`OffsetCorrection` the twin adds (:attr:`DivergenceMonitor.corrections`).

An event is ``{"t", "channel", "kind", "magnitude", "cause", ...}``; ``t`` is when the monitor
knew: the rig time of the frame it knew on (s, the frame's sequence number since the run's first
frame times T), the time base of every report of a run.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from twin.lockstep.detectors import Cusum, FrequencyTracker
from twin.lockstep.events import Event
from twin.lockstep.observer import CHANNELS, TwinTick
from twin.loop.configuration import MonitorSettings

RESIDUALS = (*CHANNELS, "torque")
# Excitations (torque jumps) whose vibration frequencies set each gauge's nominal ratio.
LEARN_EXCITATIONS = 3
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
LINK_OF_GAUGE = {"C1": "crank", "C3": "follower"}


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
class _Learned:
    """What the first seconds taught: noise level, excitation gain, baseline per residual."""

    sigma: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    gain: np.ndarray = field(default_factory=lambda: np.zeros(4))
    averaged_sigma: np.ndarray = field(default_factory=lambda: np.ones(3))
    baseline: np.ndarray = field(default_factory=lambda: np.zeros(4))
    frequency_ratio: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Nominal (measured / twin) frequency ratio and its spread, per gauge and direction."""


class DivergenceMonitor:
    """Watch the lockstep twin's residuals and raise :class:`Event` s (see the module docstring).

    After an event on a channel, that channel is held for ``hold_s`` (no new alarm from it) and
    then re-armed at its new level; a sensor offset or a drive gain that the twin accommodates
    (:meth:`~twin.lockstep.observer.LockstepTwin.accommodate`) brings its residual back instead.

    Parameters
    ----------
    settings : MonitorSettings
    tick_s : float
        T, the frame period (s).
    """

    def __init__(self, settings: MonitorSettings, tick_s: float) -> None:
        self.settings = settings
        self.tick_s = tick_s
        self.learned = _Learned()
        self.events: list[Event] = []
        self._history: deque[np.ndarray] = deque(maxlen=int(round(1.0 / tick_s)))
        self._learning: list[np.ndarray] = []
        self._avg = [deque(maxlen=n) for n in settings.average_ticks]
        self._cusum = [Cusum(settings.cusum_drift, settings.cusum_threshold) for _ in CHANNELS]
        self._trackers = {g: FrequencyTracker(tick_s) for g in TRACKED_GAUGES}
        self._excitation = 0.0
        self._last_torque = math.nan
        self._torque_since: float | None = None
        self._alarm: dict | None = None
        self._held_until = dict.fromkeys(RESIDUALS, -math.inf)
        self._confirming: dict[str, tuple[float, list[float]]] = {}
        self.corrections: list[OffsetCorrection] = []
        self._off_nominal: set[tuple[str, float]] = set()
        self._ratios: dict[tuple[str, float], list[float]] = {}
        self._recent_ratios: dict[tuple[str, float], deque[float]] = {}
        self._excitation_sign = 0.0
        self._settle_until = -math.inf
        self._tracked = False
        self._last_t = math.nan

    def update(self, tick: TwinTick, measured_c1: float, measured_c3: float) -> list[Event]:
        """One frame; returns the events raised on it."""
        t = tick.t_s
        # Ticks since the last frame seen: more than one when the host skipped frames.
        n_ticks = 1 if math.isnan(self._last_t) else max(1, round((t - self._last_t) /
                                                                   self.tick_s))
        self._last_t = t
        self._excite(tick.applied_torque_nm, counts=t >= self._settle_until)
        raw = np.array([*tick.residual, tick.torque_disturbance_nm])
        if not tick.tracking:
            if self._tracked:                  # not the drive's first enabling at the start
                for tracker in self._trackers.values():
                    tracker.abandon()
                self._settle_until = t + RETRACK_SETTLE_S
            return []
        self._tracked = True
        if t < self._settle_until:
            return []
        if t < self.settings.learn_s:
            self._learning.append(np.array([*raw, self._excitation, tick.applied_torque_nm]))
            self._feed_trackers(tick, measured_c1, measured_c3, t, n_ticks)
            return []
        if np.isnan(self.learned.sigma).all():
            self._finish_learning()
        r = raw - self.learned.baseline
        self._confirm(t, r)
        sigma = self._sigma()
        events: list[Event] = []
        events += self._spikes(t, r, r[:3] / sigma[:3])
        self._shifts(t, r[:3] / sigma[:3])
        self._torque(t, r[3])
        events += self._feed_trackers(tick, measured_c1, measured_c3, t, n_ticks)
        sample = np.append(r, tick.applied_torque_nm)
        if self._alarm is not None:
            self._alarm["after"].append(sample)
            if t >= self._alarm["t"] + self.settings.classify_s:
                events += self._classify(t, tick)
        else:
            self._history.append(sample)
        self.events += events
        return events

    # --- noise levels ---------------------------------------------------------------------

    def _excite(self, torque_nm: float, counts: bool = True) -> None:
        """Update the excitation memory; a torque jump starts the trackers' measurement
        when it ``counts``."""
        decay = math.exp(-self.tick_s / self.settings.excitation_memory_s)
        jump = 0.0 if math.isnan(self._last_torque) else abs(torque_nm - self._last_torque)
        quiet_before = self._excitation < 0.2
        self._excitation = max(jump, self._excitation * decay)
        if jump > 0.2 and counts:
            if quiet_before:            # the first jump of an excitation gives its direction
                self._excitation_sign = math.copysign(1.0, torque_nm - self._last_torque)
            for tracker in self._trackers.values():
                tracker.excite()
        self._last_torque = torque_nm

    def _finish_learning(self) -> None:
        data = np.array(self._learning) if self._learning else np.zeros((1, 6))
        floor = np.array(self.settings.noise_floor)
        resid, excitation = data[:, :4], data[:, 4]
        quiet = excitation < 0.05
        sample = resid[quiet] if quiet.sum() > 20 else resid
        med = np.median(sample, axis=0)
        self.learned.sigma = np.maximum(1.4826 * np.median(np.abs(sample - med), axis=0), floor)
        self.learned.baseline = med
        busy = excitation > 0.2
        if busy.any():
            excess = np.abs(resid[busy] - med) / excitation[busy, None]
            self.learned.gain = 1.5 * np.percentile(excess, 99, axis=0)
        # The spread of each channel's averaged, normalised residual on the quiet frames (it is
        # 1/sqrt(n) only if the residual is white; quantisation and model error are not).
        sigma = np.sqrt(self.learned.sigma**2 + (self.learned.gain * excitation[:, None]) ** 2)
        z = (resid - med) / sigma
        for j, n in enumerate(self.settings.average_ticks):
            if z.shape[0] < 4 * n:
                continue
            m = np.convolve(z[:, j], np.ones(n) / n, mode="valid")
            q = quiet[n - 1:]
            m = m[q] if q.sum() > 20 else m
            self.learned.averaged_sigma[j] = max(1.4826 * np.median(np.abs(m - np.median(m))),
                                                 1.0 / math.sqrt(n))
        self._history.extend(np.column_stack([resid - med, data[:, 5]])[-self._history.maxlen:])

    def _sigma(self) -> np.ndarray:
        s = self.learned
        return np.sqrt(s.sigma**2 + (s.gain * self._excitation) ** 2)

    def _held(self, channel: str, t: float) -> bool:
        return t < self._held_until[channel]

    # --- detectors ------------------------------------------------------------------------

    def _spikes(self, t: float, r: np.ndarray, z: np.ndarray) -> list[Event]:
        for j, name in enumerate(CHANNELS):
            if not self._held(name, t) and abs(z[j]) > self.settings.spike_sigma:
                where = "encoder" if name == "alpha" else name
                event = Event(t, name, "spike", float(r[j]), "sensor", where,
                              {"offset": float(r[j])},
                              f"{name} jumped by {r[j]:+.4g} ({z[j]:+.0f} sigma) in one frame")
                self._held_until[name] = t + self.settings.classify_s
                self._confirming[name] = (t + self.settings.classify_s, [])
                self._alarm = None
                return [event]
        return []

    def _confirm(self, t: float, r: np.ndarray) -> None:
        """Gather each spiked channel's residual after its spike; at the window's end, the
        median is the correction of the offset taken in (whole sectors for the encoder)."""
        for name in list(self._confirming):
            until, values = self._confirming[name]
            values.append(float(r[CHANNELS.index(name)]))
            if t < until:
                continue
            del self._confirming[name]
            delta = float(np.median(values))
            if name == "alpha":
                delta = float(round(delta))
            if delta:
                self.corrections.append(OffsetCorrection(t, name, delta))

    def _shifts(self, t: float, z: np.ndarray) -> None:
        for j, name in enumerate(CHANNELS):
            self._avg[j].append(z[j])
            if self._held(name, t) or len(self._avg[j]) < self._avg[j].maxlen:
                continue
            mean = math.fsum(self._avg[j]) / len(self._avg[j]) / self.learned.averaged_sigma[j]
            if self._cusum[j].update(mean):
                self._raise_alarm(t, name, "shift")
                self._cusum[j].reset()

    def _torque(self, t: float, dev: float) -> None:
        limit = math.hypot(self.settings.torque_threshold_nm,
                           self.learned.gain[3] * self._excitation)
        if abs(dev) < limit or self._held("torque", t):
            self._torque_since = None
            return
        if self._torque_since is None:
            self._torque_since = t
        if t - self._torque_since >= self.settings.torque_hold_s:
            self._raise_alarm(self._torque_since, "torque", "disturbance")

    def _feed_trackers(self, tick: TwinTick, c1: float, c3: float, t: float, n_ticks: int
                       ) -> list[Event]:
        """Feed the frequency trackers (the frame ``n_ticks`` ticks after the last one seen).

        Each gauge's measurements are kept apart by the direction of the excitation that rang
        the link (a step up ends at the other pose than a step down): the first
        ``LEARN_EXCITATIONS`` of each direction set its nominal ratio and spread, later ones
        are judged by the median of the last ``LEARN_EXCITATIONS`` of that direction.
        """
        out = []
        twin_hz = {"C1": tick.link_frequencies_hz[0], "C3": tick.link_frequencies_hz[2]}
        for gauge, value in (("C1", c1), ("C3", c3)):
            if gauge not in self._trackers:
                continue
            ratio = self._trackers[gauge].update(value, twin_hz[gauge], n_ticks)
            if ratio is None:
                continue
            key = (gauge, self._excitation_sign)
            seen = self._ratios.setdefault(key, [])
            if len(seen) < LEARN_EXCITATIONS:
                seen.append(ratio)
                if len(seen) == LEARN_EXCITATIONS:
                    self.learned.frequency_ratio[f"{gauge} {'up' if key[1] > 0 else 'down'}"] = (
                        float(np.median(seen)), float(np.ptp(seen)))
                continue
            recent = self._recent_ratios.setdefault(key, deque(maxlen=LEARN_EXCITATIONS))
            recent.append(ratio)
            nominal, spread = float(np.median(seen)), float(np.ptp(seen))
            change = float(np.median(recent)) / nominal - 1.0
            # The learned spread widens the tolerance: the crank's closed-loop ringing, damped
            # by Kc1 and bent quasi-statically by the 45 deg motion, scatters by +-3.5 % from
            # one excitation to the next (so a 5 % shift cannot be told from it), the
            # follower's by 0.5 %.
            tolerance = max(self.settings.frequency_tolerance, 3.0 * spread / nominal)
            if abs(change) <= tolerance:
                self._off_nominal.discard(key)
            elif len(recent) == recent.maxlen and key not in self._off_nominal:
                self._off_nominal.add(key)
                link = LINK_OF_GAUGE[gauge]
                out.append(Event(t, gauge, "frequency", change, "stiffness", link,
                                 {"ej_factor": (1.0 + change) ** 2},
                                 f"{link} vibration {change:+.1%} from its nominal ratio to "
                                 f"the twin's mode ({twin_hz[gauge]:.2f} Hz; median of the "
                                 f"last {recent.maxlen} like excitations, tolerance "
                                 f"{tolerance:.1%})"))
        return out

    # --- isolation ------------------------------------------------------------------------

    def _raise_alarm(self, t: float, channel: str, kind: str) -> None:
        if self._alarm is None:
            self._alarm = {"t": t, "channel": channel, "kind": kind,
                           "before": np.array(self._history), "after": []}

    def _classify(self, t: float, tick: TwinTick) -> list[Event]:
        alarm, self._alarm = self._alarm, None
        before = alarm["before"] if len(alarm["before"]) else np.zeros((1, 5))
        after = np.array(alarm["after"])
        shift = np.median(after[:, :4], axis=0) - np.median(before[:, :4], axis=0)
        noise = self.learned.sigma * np.append(self.learned.averaged_sigma, 1.0)
        z = shift / noise
        for c in self._cusum:
            c.reset()
        if np.max(np.abs(z)) < 3.0:
            return []                                   # the alarm is not confirmed
        channel, cause, where, estimate = self._cause(z, shift, tick, after)
        j = RESIDUALS.index(channel)
        if cause not in ("sensor", "actuator"):
            # Hold every channel, then re-arm at the new level: what was just explained (and
            # cannot be taken into the twin) is the new normal.
            for name in RESIDUALS:
                self._held_until[name] = t + self.settings.hold_s
            self.learned.baseline = self.learned.baseline + np.median(after[:, :4], axis=0)
            self._history.clear()
            repeat = [e for e in self.events if (e.cause, e.where) == (cause, where)]
            if repeat and t - repeat[-1].t < 4 * self.settings.hold_s:
                return []                               # the same diagnosis, still standing
        else:
            self._held_until[channel] = t + self.settings.hold_s
        return [Event(t, channel, alarm["kind"] if channel == alarm["channel"] else "shift",
                      float(shift[j]), cause, where, estimate,
                      "shifts since the alarm at " f"{alarm['t']:.3f} s: " + ", ".join(
                          f"{n} {d:+.3g} ({v:+.1f} sigma)" for n, d, v in
                          zip(RESIDUALS, shift, z)))]

    def _cause(self, z: np.ndarray, shift: np.ndarray, tick: TwinTick, after: np.ndarray
               ) -> tuple[str, str, str, dict]:
        za, z1, z3, zd = np.abs(z)
        # A heavier (lighter) tip needs more (less) holding torque, sags the crank and bends it
        # more (less): torque, crank angle and C1 residuals move together, with one sign.
        same_sign = np.sign(shift[0]) == np.sign(shift[1]) == np.sign(shift[3]) != 0
        if (zd >= 3.0 and (za >= 3.0 or z1 >= 3.0)) or (
                z1 >= 3.0 and same_sign and max(za, zd) >= 1.5):
            return "torque" if zd >= z1 else "C1", "load", "tip", {"torque_nm": float(shift[3])}
        if zd >= 3.0 and abs(shift[3]) >= self.settings.torque_threshold_nm:
            torque = float(np.median(after[:, 4]))
            estimate = ({"torque_gain": 1.0 + shift[3] / torque}
                        if abs(torque) > 0.1 else {"torque_offset_nm": float(shift[3])})
            return "torque", "actuator", "drive", estimate
        gauges = {"C1": z1, "C3": z3}
        strongest = max(gauges, key=gauges.get)
        others = [v for k, v in (("alpha", za), *gauges.items()) if k != strongest]
        if gauges[strongest] >= 3.0 and max(others) < 0.5 * gauges[strongest]:
            j = CHANNELS.index(strongest)
            static = tick.twin_c1_per_m if strongest == "C1" else tick.twin_c3_per_m
            ratio = shift[j] / static if static else math.inf
            if -0.5 < ratio < 1.0:
                return strongest, "stiffness", LINK_OF_GAUGE[strongest], {
                    "ej_factor": 1.0 / (1.0 + ratio)}
            return strongest, "sensor", strongest, {"offset": float(shift[j])}
        if za >= 3.0 and max(z1, z3) < 0.5 * za:
            return "alpha", "model", "crank angle alone", {}
        strongest = RESIDUALS[int(np.argmax(np.abs(z)))]
        return strongest, "model", "several channels", {}
