"""Step-response features of Table 4 of [Trevisani 2003], and the decay of the link vibrations.

Every time is measured from the step instant of the reference (0.1 s in the experiment), the
usual origin of time-response specifications; the rise time is a difference of two instants and
has no origin.  (Measured from t = 0 instead, the paper's 0.122 s response time would put the 50 %
crossing 22 ms after the step, within a 180 ms rise time: not possible, so Table 4 counts from
the step.)  Crossing instants are interpolated linearly between samples.  Percentages are of the
step amplitude (the paper's 5.78 deg ~ 12.84 % of 45 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.vibration import detrend_previous_mean
from twin.loop.experiments import StepRun

SETTLING_BAND = 0.05        # +-5 % of the step
RISE_LEVELS = (0.1, 0.9)    # 10-90 %
RESPONSE_LEVEL = 0.5        # 50 %
DECAY_FRACTION = 0.1        # 10 % of the post-step envelope


@dataclass(frozen=True)
class StepResponseFeatures:
    """Features of one step response (times in s from the step instant, angles in deg).

    ``nan`` marks a feature the record does not reach (never crossing, never settling, still
    vibrating at its end).
    """

    overshoot_deg: float
    overshoot_pct: float
    settling_time_s: float
    rise_time_s: float
    response_time_s: float
    peak_torque_nm: float
    c1_decay_s: float
    c3_decay_s: float


def first_crossing_s(t_s: np.ndarray, y: np.ndarray, level: float, t_from_s: float) -> float:
    """First instant at or after ``t_from_s`` where ``y`` reaches ``level`` from below (s)."""
    idx = np.nonzero((y >= level) & (t_s >= t_from_s))[0]
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0 or t_s[i - 1] < t_from_s or y[i - 1] >= level:
        return float(t_s[i])
    return float(t_s[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t_s[i] - t_s[i - 1]))


def settling_instant_s(t_s: np.ndarray, y: np.ndarray, target: float, half_band: float,
                       t_from_s: float) -> float:
    """Instant after which ``y`` stays within ``target +- half_band`` to the end of the record.

    NaN if the last sample is outside the band.
    """
    sel = t_s >= t_from_s
    t, err = t_s[sel], np.abs(y[sel] - target)
    outside = np.nonzero(err > half_band)[0]
    if outside.size == 0:
        return float(t[0])
    i = int(outside[-1])
    if i == t.size - 1:
        return math.nan
    return float(t[i] + (err[i] - half_band) / (err[i] - err[i + 1]) * (t[i + 1] - t[i]))


def step_features(t_s: np.ndarray, alpha_rad: np.ndarray, step_time_s: float,
                  initial_rad: float, final_rad: float) -> tuple[float, float, float, float,
                                                                 float]:
    """(overshoot deg, overshoot %, settling s, rise s, response s) of a crank-angle step.

    Overshoot is the largest excursion beyond the final value (the reference), 0 if none;
    settling is into +-5 % of the step; rise is from 10 % to 90 % of the step; response is the
    50 % crossing.  Times from ``step_time_s``.
    """
    t, a = np.asarray(t_s, float), np.asarray(alpha_rad, float)
    step = final_rad - initial_rad
    # Work in the step's direction so that "reaches from below" holds for negative steps too.
    y = (a - initial_rad) / step
    after = t >= step_time_s
    overshoot = max(0.0, float(np.max(y[after])) - 1.0)
    rise = (first_crossing_s(t, y, RISE_LEVELS[1], step_time_s)
            - first_crossing_s(t, y, RISE_LEVELS[0], step_time_s))
    response = first_crossing_s(t, y, RESPONSE_LEVEL, step_time_s) - step_time_s
    settling = settling_instant_s(t, y, 1.0, SETTLING_BAND, step_time_s) - step_time_s
    return (math.degrees(overshoot * abs(step)), 100.0 * overshoot, settling, rise, response)


def curvature_decay_s(t_s: np.ndarray, curvature_per_m: np.ndarray, step_time_s: float,
                      n_detrend_samples: int) -> float:
    """Time (s from the step) after which the curvature oscillation stays below 10 % of its
    largest post-step amplitude.

    The curvature is detrended as the controller does it (minus the mean of the previous
    ``n_detrend_samples``), so only the oscillation is measured.  NaN if it still exceeds the
    threshold within the last ``n_detrend_samples`` of the record (not shown to have decayed),
    and NaN if no finite sample follows the step (a record cut short, frames a rig never sent).
    """
    t = np.asarray(t_s, float)
    cbar = np.abs(detrend_previous_mean(curvature_per_m, n_detrend_samples))
    after = t >= step_time_s
    measured = after & np.isfinite(cbar)
    if not measured.any():
        return math.nan
    threshold = DECAY_FRACTION * float(np.max(cbar[measured]))
    above = np.nonzero(measured & (cbar >= threshold))[0]
    i = int(above[-1])
    if i >= t.size - n_detrend_samples:
        return math.nan
    return float(t[i + 1] - step_time_s)


def detrended_rms(t_s: np.ndarray, curvature_per_m: np.ndarray, n_detrend_samples: int,
                  window_s: tuple[float, float]) -> float:
    """RMS (1/m) of the detrended curvature over ``window_s`` = (start, end) in s."""
    t = np.asarray(t_s, float)
    cbar = detrend_previous_mean(curvature_per_m, n_detrend_samples)
    sel = (t >= window_s[0]) & (t <= window_s[1])
    return float(np.sqrt(np.mean(cbar[sel] ** 2)))


def response_features(t_s: np.ndarray, alpha_rad: np.ndarray, c1_per_m: np.ndarray,
                      c3_per_m: np.ndarray, torque_nm: np.ndarray, step_time_s: float,
                      initial_rad: float, final_rad: float, n_detrend_samples: int
                      ) -> StepResponseFeatures:
    """All the features of one closed-loop step record (arrays sampled at the loop's ticks)."""
    over_deg, over_pct, settling, rise, response = step_features(t_s, alpha_rad, step_time_s,
                                                                 initial_rad, final_rad)
    return StepResponseFeatures(
        over_deg, over_pct, settling, rise, response,
        peak_torque_nm=float(np.max(np.abs(torque_nm))),
        c1_decay_s=curvature_decay_s(t_s, c1_per_m, step_time_s, n_detrend_samples),
        c3_decay_s=curvature_decay_s(t_s, c3_per_m, step_time_s, n_detrend_samples))


def step_run_features(run: StepRun) -> StepResponseFeatures:
    """The features of a :class:`~twin.loop.experiments.StepRun`, from the plant's true signals."""
    cols = run.columns()
    reference = run.experiment.reference()
    return response_features(cols["t_s"], cols["alpha_rad"], cols["c1_per_m"], cols["c3_per_m"],
                             cols["torque_nm"], reference.step_time_s, reference.initial_rad,
                             reference.final_rad, run.n_detrend_samples)
